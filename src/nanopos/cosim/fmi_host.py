"""Importer side: one FMU instance driven through ``fmpy.fmi2.FMU2Slave`` (an FMI 3.0
Co-Simulation FMU, such as the native twins of ``build/fmus/fmi3``: ``fmpy.fmi3.FMU3Slave``).

Used by the co-simulation master and the tests.  Value references are always
looked up by name from the model description; each FMU archive is extracted
once per process (``extracted``); log messages of the instance are kept in
``logs`` as ``(status, message)`` and mirrored to a Python ``logging`` logger.
"""

from __future__ import annotations

import atexit
import logging
import shutil
import weakref
from pathlib import Path

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

__all__ = ["FmuInstance", "extracted", "FmiError", "STATUS_NAMES", "exit_process", "binaries_loaded"]

log = logging.getLogger("nanopos.fmi")

STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}

#: FMI 3.0 variable types as the FMI 2.0 names the master and the tests speak of
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}


def is_fmi3(md) -> bool:
    """Is this model description an FMI 3.0 one?"""
    return str(md.fmiVersion).startswith("3.")


def type_name(v, fmi3: bool) -> str:
    """The variable's type as FMI 2.0 names it (Float64 -> Real, Int32 -> Integer)."""
    return FMI3_TYPES.get(v.type, v.type) if fmi3 else v.type


_EXTRACTED: dict[str, tuple[float, object, str]] = {}
_LIVE: "weakref.WeakSet[FmuInstance]" = weakref.WeakSet()


def _cleanup():
    # An instance still alive when the interpreter exits corrupts the heap inside
    # pythonfmu's binary ("corrupted double-linked list"): free them all first.
    for inst in list(_LIVE):
        inst.free()
    for _, _, d in _EXTRACTED.values():
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_cleanup)


def extracted(path: str | Path):
    """(model description, unzip folder) of an FMU, extracted once per process
    (again if the file changed)."""
    path = str(Path(path).resolve())
    mtime = Path(path).stat().st_mtime
    hit = _EXTRACTED.get(path)
    if hit is None or hit[0] != mtime:
        md = read_model_description(path)
        d = extract(path)
        _EXTRACTED[path] = (mtime, md, d)
        hit = _EXTRACTED[path]
    return hit[1], hit[2]


def binaries_loaded() -> bool:
    """True once this process has loaded an FMU binary (pythonfmu or other)."""
    try:
        with open("/proc/self/maps") as fh:
            return "/binaries/linux64/" in fh.read()
    except OSError:
        return False


def exit_process(status: int = 0):
    """End a program that loaded pythonfmu FMU binaries, keeping its exit status.

    pythonfmu 0.7.0's binary destroys its global interpreter state twice in the C
    exit handlers; about one process exit in ten then aborts with "corrupted
    double-linked list" (exit code 134) after all the work is done.  Free every
    instance, flush, and leave with ``os._exit`` when a binary is loaded;
    otherwise exit normally.  See docs/drop-in.md.
    """
    import os
    import sys

    for inst in list(_LIVE):
        inst.free()
    if binaries_loaded():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(status))
    sys.exit(status)


class FmiError(RuntimeError):
    """A bad FMI status, naming the FMU instance, the call and the time."""


class FmuInstance:
    """One co-simulation instance: instantiate, set parameters, initialise."""

    def __init__(
        self,
        path: str | Path,
        instance_name: str,
        params: dict | None = None,
        start_time: float = 0.0,
        stop_time: float | None = None,
        logging_on: bool = True,
    ):
        self.path = Path(path)
        self.name = instance_name
        self.md, self.dir = extracted(path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []
        self.time = start_time
        self.fmi3 = is_fmi3(self.md)
        if self.fmi3:
            self._init_fmi3(instance_name, params, start_time, stop_time, logging_on)
            return

        def _logger(env, name, status, category, message):
            msg = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            self.logs.append((int(status), msg))
            log.log(logging.ERROR if status >= 2 else logging.INFO, "%s: %s", instance_name, msg)

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb  # keep the ctypes callbacks alive
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        self._live = False
        self.call("instantiate", lambda: self.fmu.instantiate(callbacks=cb, loggingOn=logging_on))
        self._live = True
        _LIVE.add(self)
        try:
            self.call(
                "setupExperiment", lambda: self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
            )
            self.call("enterInitializationMode", self.fmu.enterInitializationMode)
            for k, v in (params or {}).items():
                self.set(k, v)
            self.call("exitInitializationMode", self.fmu.exitInitializationMode)
        except BaseException:
            self.free()
            raise

    def _init_fmi3(self, instance_name, params, start_time, stop_time, logging_on):
        """The FMI 3.0 lifecycle up to step mode: fmi3InstantiateCoSimulation (no event mode,
        no early return), fmi3EnterInitializationMode, the start values, fmi3ExitInitializationMode."""
        from fmpy.fmi3 import FMU3Slave

        def _log_message(env, status, category, message):
            msg = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            self.logs.append((int(status), msg))
            log.log(logging.ERROR if status >= 2 else logging.INFO, "%s: %s", instance_name, msg)

        self._log_message = _log_message
        self.fmu = FMU3Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        self._live = False
        self.call("instantiate", lambda: self.fmu.instantiate(loggingOn=logging_on, logMessage=_log_message))
        self._live = True
        _LIVE.add(self)
        try:
            self.call(
                "enterInitializationMode",
                lambda: self.fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time),
            )
            for k, v in (params or {}).items():
                self.set(k, v)
            self.call("exitInitializationMode", self.fmu.exitInitializationMode)
        except BaseException:
            self.free()
            raise

    # ---- errors ------------------------------------------------------------
    def call(self, what: str, fn):
        n_logs = len(self.logs)
        try:
            return fn()
        except FmiError:
            raise
        except Exception as exc:  # fmpy raises FMICallException on a bad status
            said = "; ".join(m.strip() for _, m in self.logs[n_logs:]) or "no log message"
            raise FmiError(
                f"FMU instance {self.name!r} ({self.path.name}): {what} failed "
                f"at t = {self.time:.9g} s: {exc} [{said}]"
            ) from exc

    # ---- values by name ------------------------------------------------------
    def vr(self, name: str) -> int:
        try:
            return self.vars[name].valueReference
        except KeyError:
            raise KeyError(f"{self.path.name}: no variable named {name!r}; has {sorted(self.vars)}") from None

    def type_of(self, name: str) -> str:
        """Real, Integer, Boolean or String (an FMI 3.0 Float64 is a Real, an Int32 an Integer)."""
        return type_name(self.vars[name], self.fmi3)

    def set(self, name: str, value) -> None:
        t = self.type_of(name) if name in self.vars else None
        vr = self.vr(name)
        if self.fmi3:
            fn = {
                "Real": (self.fmu.setFloat64, float),
                "Integer": (self.fmu.setInt32, int),
                "Boolean": (self.fmu.setBoolean, bool),
                "String": (self.fmu.setString, str),
            }.get(t)
            if fn is None:
                raise TypeError(f"{name}: unsupported type {t}")
            self.call(f"{fn[0].__name__}({name}={value!r})", lambda: fn[0]([vr], [fn[1](value)]))
            return
        if t == "Real":
            self.call(f"setReal({name}={value!r})", lambda: self.fmu.setReal([vr], [float(value)]))
        elif t == "Integer":
            self.call(f"setInteger({name}={value!r})", lambda: self.fmu.setInteger([vr], [int(value)]))
        elif t == "Boolean":
            self.call(f"setBoolean({name}={value!r})", lambda: self.fmu.setBoolean([vr], [bool(value)]))
        elif t == "String":
            self.call(f"setString({name}={value!r})", lambda: self.fmu.setString([vr], [str(value)]))
        else:
            raise TypeError(f"{name}: unsupported type {t}")

    def get(self, name: str):
        t = self.type_of(name) if name in self.vars else None
        vr = self.vr(name)
        if self.fmi3:
            fn = {
                "Real": self.fmu.getFloat64,
                "Integer": self.fmu.getInt32,
                "Boolean": self.fmu.getBoolean,
                "String": self.fmu.getString,
            }[t]
            return self.call(f"{fn.__name__}({name})", lambda: fn([vr]))[0]
        if t == "Real":
            return self.call(f"getReal({name})", lambda: self.fmu.getReal([vr]))[0]
        if t == "Integer":
            return self.call(f"getInteger({name})", lambda: self.fmu.getInteger([vr]))[0]
        if t == "Boolean":
            return self.call(f"getBoolean({name})", lambda: self.fmu.getBoolean([vr]))[0]
        return self.call(f"getString({name})", lambda: self.fmu.getString([vr]))[0]

    def do_step(self, t: float, h: float) -> None:
        self.time = t
        self.call(f"doStep(t={t!r}, h={h!r})", lambda: self.fmu.doStep(t, h))

    def free(self) -> None:
        if self._live:
            self._live = False
            try:
                self.fmu.terminate()
            except Exception:
                pass
            try:
                # fmi2FreeInstance only: the shared library stays loaded for the life
                # of the process.  A pythonfmu binary creates Python objects whose
                # code lives in the library; unloading it (fmpy's freeLibrary) leaves
                # them dangling and the garbage collector crashes on them later.
                if self.fmi3:
                    self.fmu.fmi3FreeInstance(self.fmu.component)
                else:
                    self.fmu.fmi2FreeInstance(self.fmu.component)
            except Exception:
                pass

    def __del__(self):  # an instance never freed would crash the process at exit
        try:
            self.free()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.free()
        return False
