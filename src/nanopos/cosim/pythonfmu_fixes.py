"""Workarounds of pythonfmu 0.7.0's binary, in one module: delete it (and its five uses
in :mod:`nanopos.cosim.slave`) when pythonfmu is fixed.

* :class:`SlaveMeta` - the binary's ``findClass`` leaks a class object per
  fmi2Instantiate and releases the module namespace once too often;
* :func:`keep_alive_through_fatal` - the binary releases the instance, its class and
  the log queue once more per exception that reaches it;
* :func:`drop_leaked_path_entry` / :func:`keep_one_resources_entry` - the binary leaks
  the resource folder's string and puts it in front of ``sys.path`` at every
  fmi2Instantiate;
* :func:`release_interpreter_state_first_at_exit` - the binary releases its global
  interpreter state twice when the process exits (a heap corruption: exit 134 or 139
  after a clean run, under any host on Linux);
* the slave's ``declare`` must be called from the FMU class's own ``__init__`` (the
  binary crashes at the second fmi2Instantiate of a class that inherits the registering
  ``__init__``): a rule for the FMU scripts, nothing here.

``tests/test_fmu_memory.py`` measures what each one saves.
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys
from abc import ABCMeta

from pythonfmu import Fmi2Slave


class SlaveMeta(ABCMeta):
    """Metaclass of the slaves: what pythonfmu 0.7.0's ``findClass`` sees.

    At every fmi2Instantiate the binary executes the FMU script's source once more, in
    the module's namespace with fresh locals, looks at every class that lands in those
    locals, keeps (for ever) the list of each one's MRO and the ``repr`` of each MRO
    entry, then takes the slave class by name from the *module*.  Without help every
    instance left a new class object behind (about 2 kB, plus its functions).

    So the class statement run again in the module that already defines the class
    gives back a *stand-in*: a class of the same name deriving from ``Fmi2Slave``
    only (the shortest MRO the binary accepts, four entries), made once.  The binary
    finds it in the locals, then the real class in the module.  The FMU scripts import
    modules only, so that the stand-in is the one class in those locals (with another
    slave class there, e.g. an imported base, the binary must rank the real class's
    deeper MRO first: it gets the real class).

    The same function releases the module's namespace dict once more than it holds it
    (a borrowed reference passed to ``Py_DECREF``); the class objects it used to leak
    held the dict alive.  We take that one reference back here, once per execution of
    the class statement, i.e. once per ``findClass`` (one slave class per FMU script:
    ``build_fmus.model_name``).  The leak left: about 0.7 kB per fmi2Instantiate, the
    binary's own (the MRO list and reprs of ``Fmi2Slave``, ``ABC``, ``object``).
    """

    def __new__(mcls, name, bases, ns, **kwargs):
        # findClass's execution: module-level code whose globals are the namespace of the
        # module that already defines the class, with locals of their own
        frame = sys._getframe(1)
        g = frame.f_globals
        old = g.get(name)
        if (
            frame.f_locals is not g
            and isinstance(old, mcls)
            and old.__module__ == g.get("__name__")
            and ns.get("__qualname__") == name == old.__qualname__
        ):
            if any(isinstance(v, type) and issubclass(v, Fmi2Slave) for v in frame.f_locals.values()):
                # another slave class in the namespace (a script importing e.g. NanoposSlave
                # by name): findClass takes the one with Fmi2Slave deepest in its MRO, so it
                # must see the real class; it leaks the MROs of both (the scripts of this
                # project import modules only)
                cell = ns.get("__classcell__")
                if cell is not None:
                    cell.cell_contents = old
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(g))
                return old
            stub = old.__dict__.get("_findclass_stand_in")
            if stub is None:
                stub = super().__new__(
                    mcls, name, (Fmi2Slave,), {"__module__": old.__module__, "__qualname__": name}
                )
                type.__setattr__(old, "_findclass_stand_in", stub)
            cell = ns.get("__classcell__")  # zero-argument super() in the body: the stand-in
            if cell is not None:
                cell.cell_contents = stub
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(g))
            return stub
        return super().__new__(mcls, name, bases, ns, **kwargs)

    def __repr__(cls):
        # the same short string every time: the binary's findClass takes (and never
        # releases) the repr of every class of the slave's MRO at each fmi2Instantiate
        r = cls.__dict__.get("_repr_cache")
        if r is None:
            r = f"<slave class {cls.__qualname__}>"
            type.__setattr__(cls, "_repr_cache", r)
        return r


def keep_alive_through_fatal(slave):
    """Work around a reference-count bug of pythonfmu 0.7.0's binary.

    When a Python exception reaches it, the binary releases its references to
    the slave instance, the slave class and the log queue (``cleanPyObject``),
    and releases them again when the instance is freed.  One extra reference
    each per exception that reaches it keeps the counts right: the objects are
    freed with the instance, not while still in use (the host process would
    crash later, in the garbage collector)."""
    for obj in (slave, type(slave), slave.log_queue):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def drop_leaked_path_entry():
    """Remove sys.path[0], the copy of the resource folder that pythonfmu 0.7.0's
    binary has just put there, and release the reference the binary keeps on it.

    The binary creates the string (``PyUnicode_FromString``) and inserts it
    (``PyList_Insert``, which takes a reference of its own) without releasing its
    creation reference: each fmi2Instantiate left one string (about 80 bytes) and
    one more sys.path entry behind.  The reference is released only when the count
    shows exactly that unowned reference (list, binary, ``s``, getrefcount's argument):
    a binary without the fault, or an entry someone else put there, is left alone."""
    s = sys.path[0]
    if sys.getrefcount(s) == 4:
        del sys.path[0]
        ctypes.pythonapi.Py_DecRef(ctypes.py_object(s))


def keep_one_resources_entry(resources) -> None:
    """The binary puts the resource folder in front of sys.path at every fmi2Instantiate:
    keep one entry per folder (a host that instantiates 10,000 times would otherwise search
    10,000 folders at each later import)."""
    if resources and sys.path[:1] == [resources] and resources in sys.path[1:]:
        drop_leaked_path_entry()


#: the FMU binaries (dlopen handles) whose interpreter state is released at exit already,
#: and the FMU folders looked at (a later fmi2Instantiate from one costs a set lookup)
_RELEASED_AT_EXIT: set[int] = set()
_ROOTS_DONE: set[str] = set()


def release_interpreter_state_first_at_exit(resources) -> bool:
    """Make the process exit of pythonfmu 0.7.0's binary release its interpreter state once.

    The binary (``PySlaveInstance.cpp``) keeps a namespace-scope
    ``std::shared_ptr<PyState> pyState``, whose C++ destructor is registered with
    ``__cxa_atexit`` when the library is loaded, and has a destructor function
    (``__attribute__((destructor)) onLibraryUnload``) that calls its exported
    ``finalizePythonInterpreter()``, i.e. ``pyState = nullptr``.  The library defines
    ``STB_GNU_UNIQUE`` symbols, so glibc never unloads it (a host's ``dlclose`` does
    nothing): both run in ``exit()``, the static destructor first (``__run_exit_handlers``:
    it frees the 128-byte block of the count and the PyState, after ``Py_Finalize`` in
    the binary's thread when the binary initialised Python), then ``_dl_fini`` runs
    ``onLibraryUnload``, whose assignment to the destroyed pointer decrements the count
    in the freed block (valgrind: "Invalid read of size 4 at finalizePythonInterpreter,
    8 bytes inside a block of size 128 free'd by __run_exit_handlers").  Whether that
    write aborts depends on what the heap does with the block ("free(): corrupted
    unsorted chunks" in libgfortran's exit handler, exit 134, or a second ~PyState on
    freed memory), not on the FMU: every FMU makes the same write (valgrind shows it for
    the reference too, whose heap happens to survive it).  docs/drop-in.md, "Process exit".

    The cure from here: register the binary's own ``finalizePythonInterpreter`` with
    ``__cxa_atexit`` at the first fmi2Instantiate.  Exit handlers run last registered
    first, so it runs before the static destructor: ``pyState = nullptr`` on the live
    pointer releases the state once (``Py_Finalize`` in the binary's thread, as before),
    and the two later calls find an empty pointer and do nothing.  A C function pointer,
    no Python runs at exit (``void f(void)`` where ``__cxa_atexit`` passes one pointer
    argument: ignored under the x86-64 and AArch64 C calling conventions).  The handle taken here (``RTLD_NOLOAD``: only a binary the
    host has loaded) is never closed, so the function stays mapped until the process
    ends.  Once per binary; True when this call registered it.  Linux (glibc) only: the
    binary's Windows ``DllMain`` runs before the DLL's static destructors."""
    if not sys.platform.startswith("linux") or not resources:
        return False
    root = os.path.dirname(os.path.normpath(str(resources)))
    if root in _ROOTS_DONE or not os.path.isabs(root):  # the binary passes a path
        return False
    for path in sorted(glob.glob(os.path.join(glob.escape(root), "binaries", "*", "*.so"))):
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOW | os.RTLD_NOLOAD)
        except OSError:  # not the binary this process runs (another platform, not loaded)
            continue
        try:
            finalize = lib["finalizePythonInterpreter"]
        except AttributeError:  # the project's front (pythonfmu_front.c) or another binary
            continue
        _ROOTS_DONE.add(root)
        if lib._handle in _RELEASED_AT_EXIT:
            return False
        try:
            cxa_atexit = ctypes.CDLL(None)["__cxa_atexit"]
        except AttributeError:  # no glibc
            return False
        cxa_atexit.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
        cxa_atexit.restype = ctypes.c_int
        if cxa_atexit(ctypes.cast(finalize, ctypes.c_void_p), None, None) != 0:
            return False
        _RELEASED_AT_EXIT.add(lib._handle)
        return True
    return False
