#!/usr/bin/env python3
"""The SSP packages under OMSimulator, and Table 1 under it beside our master, libcosim and
ecos.

    python benchmarks/omsimulator_table.py --omsimulator PATH/TO/OMSimulator
        [--out results/omsimulator_table.json] [--kinds pythonfmu native]
        [--controllers GfntsmcController ...] [--freqs 25 50 ...] [--importers libcosim ecos]

OMSimulator is not installed by the project (nor in CI): pass its command-line program.
Two parts:

1. **The 8 packages as built** (``build/fmus/*Loop.ssp``, pythonfmu FMUs, and
   ``build/fmus/native/*Loop.ssp``, the native twins): each run by OMSimulator as it is
   (its annotation: fixed step 5e-5 s; its default experiment: 0.1 s; its inline set:
   ``jacobi``).  Per package: the exit status, the rows,
   the largest |u|, and the largest |y - y_ours| against our master in Jacobi order with the
   same set (nanopos.cosim.ssp), and the steps our controllers held as no sample (the
   round-off-sized last step, from their warnings in OMSimulator's log).
2. **Table 1** (the cases of ``benchmarks/jacobi_table.py``: ``scenarios/tracking.toml``'s
   paper configuration, 25/50/100/200 Hz, its windows): per case and kind a package of the
   case's values (the ``jacobi`` set: plant tau = 0) written with ``write_ssp`` from the built
   FMUs, run by OMSimulator; MAX and RMS of e = y - y_ref [um] over the measured window,
   ``ratio`` = OMSimulator / our Gauss-Seidel master (the numbers of our Table 1), beside
   our Jacobi master and, with ``--importers``, libcosim and ecos (as jacobi_table.py).

The pythonfmu FMUs need the importer's process to have libpython loaded globally and
PYTHONHOME / PYTHONPATH set (docs/drop-in.md): the script sets them for OMSimulator from
the Python that runs it.  Takes about 5 minutes here with both kinds and no other importer.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "helpers"))
sys.path.insert(0, str(ROOT / "benchmarks"))

FILE = "omsimulator_table.json"
KINDS = ("pythonfmu", "native")
N_PACKAGE = 2000  # the packages' default experiment: 0.1 s at 20 kHz


# ---- running OMSimulator ---------------------------------------------------------------
def python_env(base: dict | None = None) -> dict:
    """The environment under which a native importer can load the pythonfmu FMUs: this
    Python's libpython preloaded, PYTHONHOME and PYTHONPATH as this process has them."""
    env = dict(os.environ if base is None else base)
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    lib = Path(libdir) / name
    if not lib.is_file():
        raise FileNotFoundError(
            f"libpython not found at {lib} (sysconfig LIBDIR/INSTSONAME): "
            "a Python built with --enable-shared is needed for the pythonfmu FMUs"
        )
    env["LD_PRELOAD"] = " ".join(x for x in (str(lib), env.get("LD_PRELOAD", "")) if x)
    env["PYTHONHOME"] = sys.base_prefix
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
    return env


def omsimulator_command(
    exe: str | Path, ssp: str | Path, result: str | Path, stop_time: float, temp_dir: str | Path
) -> list[str]:
    """OMSimulator's command line for one package: its step and master from the package's
    annotation, results to a CSV file, one row per communication point."""
    return [
        str(exe),
        f"--resultFile={result}",
        f"--stopTime={stop_time!r}",
        f"--tempDir={temp_dir}",
        "--suppressPath=true",
        str(ssp),
    ]


def run_omsimulator(exe, ssp, stop_time: float, timeout: float, env: dict | None = None) -> dict:
    """Run one package: {"rc", "wall_s", "log" (the last lines), "result" (read_result)}."""
    with tempfile.TemporaryDirectory(prefix="nanopos_oms_") as tmp:
        res = Path(tmp) / "result.csv"
        cmd = omsimulator_command(exe, Path(ssp).resolve(), res, stop_time, Path(tmp) / "temp")
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=timeout)
        text = p.stdout + p.stderr
        out = {
            "rc": p.returncode,
            "wall_s": time.perf_counter() - t0,
            "held_steps_s": held_steps(text),
            "log": text.strip().splitlines()[-12:],
        }
        out["result"] = read_result(res) if res.exists() else None
    return out


# ---- reading its results -----------------------------------------------------------------
def read_result(path: str | Path) -> dict[str, np.ndarray]:
    """OMSimulator's CSV result: ``{"time": ..., "plant.y": ...}``, the system's name taken
    off every signal name (``PidLoop.plant.y`` -> ``plant.y``)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty result file")
    header = [h.strip().strip('"') for h in rows[0]]
    if header[0] != "time":
        raise ValueError(f"{path}: first column {header[0]!r}, expected 'time'")
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float).reshape(-1, len(header))
    out = {"time": data[:, 0]}
    for j, name in enumerate(header[1:], start=1):
        parts = name.split(".")
        out[".".join(parts[-2:]) if len(parts) > 2 else name] = data[:, j]
    return out


def on_grid(t: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(k, row index) of the rows at communication points t = k*h, the last row of each k
    (a point written twice; the round-off-sized last step, 2.86e-15 s, ends at the point
    it starts from up to round-off); rows further than 1e-6*h from every point left out."""
    k = np.rint(np.asarray(t) / h).astype(np.int64)
    on = np.abs(np.asarray(t) - k * h) <= 1e-6 * h
    last = {}
    for i in np.flatnonzero(on):
        last[int(k[i])] = i
    ks = np.array(sorted(last), dtype=np.int64)
    return ks, np.array([last[int(x)] for x in ks], dtype=np.int64)


def held_steps(log: str) -> list[float]:
    """The step sizes our controllers report as no sample (the round-off-sized last step:
    OMSimulator's CSV prints 12 digits, so that step's end is not a distinct time there)."""
    import re

    return [float(m) for m in re.findall(r"step size h = (\S+) s is shorter than this controller", log)]


def last_step(t: np.ndarray) -> float:
    """The size of OMSimulator's last step (the last two distinct times)."""
    u = np.unique(np.asarray(t))
    return float(u[-1] - u[-2]) if len(u) > 1 else float("nan")


def window_errors(res: dict, h: float, a: int, n: int) -> dict:
    """MAX and RMS of plant.y - ref.y_ref over communication points a..n-1 (the master's
    rows a:n), with the number of points found."""
    ks, rows = on_grid(res["time"], h)
    sel = (ks >= a) & (ks < n)
    if not np.any(sel):
        raise ValueError(f"no result rows at communication points {a}..{n - 1}")
    e = res["plant.y"][rows[sel]] - res["ref.y_ref"][rows[sel]]
    return {
        "max_error_um": float(np.max(np.abs(e))),
        "rms_error_um": float(np.sqrt(np.mean(e * e))),
        "points": int(np.sum(sel)),
        "points_expected": int(n - a),
    }


def max_dy(res: dict, h: float, y_ours: np.ndarray) -> float:
    """max |plant.y - y_ours[k]| over the communication points both have."""
    ks, rows = on_grid(res["time"], h)
    sel = ks < len(y_ours)
    return float(np.max(np.abs(res["plant.y"][rows[sel]] - np.asarray(y_ours)[ks[sel]])))


# ---- the table ---------------------------------------------------------------------------
def format_row(cell: dict, columns) -> str:
    gs = cell["gauss_seidel"]
    parts = [
        f"{cell['controller']:18s} {cell['frequency']:4d} Hz  GS {gs['max_error_um']:7.3f} / "
        f"{gs['rms_error_um']:6.3f}"
    ]
    for col in columns:
        e = cell.get(col)
        if e is None:
            parts.append(f"{col} -")
            continue
        if "error" in e:
            parts.append(f"{col} FAILED ({e['error']})")
            continue
        s = (
            f"{col} {e['max_error_um']:7.3f} / {e['rms_error_um']:6.3f} "
            f"({e['max_error_um'] / gs['max_error_um']:.3f}, {e['rms_error_um'] / gs['rms_error_um']:.3f})"
        )
        if "max_dy_vs_jacobi_master_um" in e:
            s += f" [vs our Jacobi {e['max_dy_vs_jacobi_master_um']:.1e} um]"
        if e.get("rc") not in (0, None):
            s += f" (exit {e['rc']} after a complete result)"
        parts.append(s)
    return "  ".join(parts)


def format_packages(packages: list[dict]) -> list[str]:
    out = []
    for p in packages:
        if p["rc"] != 0 or p.get("rows", 0) == 0:
            out.append(f"{p['kind']:9s} {p['package']:16s} exit {p['rc']}: " + " | ".join(p["log"][-3:]))
            continue
        held = ", ".join(f"{h:.3g}" for h in p.get("held_steps_s", [])) or "none"
        out.append(
            f"{p['kind']:9s} {p['package']:16s} exit {p['rc']}, {p['rows']} rows to t = "
            f"{p['t_end_s']:.6g} s, steps held (no sample): {held} s, max|u| "
            f"{p['max_abs_u_V']:.3f} V, max|y - ours (Jacobi)| {p['max_dy_vs_jacobi_master_um']:.1e} "
            f"um, {p['wall_s']:.1f} s"
        )
    return out


def table_columns(importers, kinds) -> list[str]:
    return ["jacobi_master", *importers, *(f"omsimulator_{k}" for k in kinds)]


# ---- the runs ------------------------------------------------------------------------------
def kind_dir(kind: str) -> Path:
    import build_fmus

    return build_fmus.DEFAULT_DEST if kind == "pythonfmu" else build_fmus.DEFAULT_DEST / "native"


def run_packages(exe, kinds, controllers, timeout, env) -> list[dict]:
    from nanopos.cosim.master import cosimulate
    from nanopos.cosim.ssp import DEFAULT_SET, H, closed_loop, coupling_plant_params

    out = []
    for kind in kinds:
        d = kind_dir(kind)
        for ctrl in controllers:
            name = ctrl.replace("Controller", "") + "Loop.ssp"
            ssp = d / name
            if not ssp.exists():
                out.append({"kind": kind, "package": name, "rc": None, "log": ["not built"]})
                continue
            r = run_omsimulator(exe, ssp, N_PACKAGE * H, timeout, env)
            rec = {
                "kind": kind,
                "package": name,
                "rc": r["rc"],
                "wall_s": r["wall_s"],
                "log": r["log"],
                "held_steps_s": r["held_steps_s"],
            }
            res = r["result"]
            if res is not None and len(res["time"]):
                comps, conns = closed_loop(d, ctrl, plant_params=coupling_plant_params(DEFAULT_SET))
                ours = cosimulate(comps, conns, 0.0, N_PACKAGE * H, H, ["plant.y"], coupling="jacobi")
                rec.update(
                    rows=int(len(res["time"])),
                    t_end_s=float(res["time"][-1]),
                    max_abs_u_V=float(np.max(np.abs(res["ctrl.u"]))),
                    max_dy_vs_jacobi_master_um=max_dy(res, H, ours["plant.y"]),
                )
            out.append(rec)
            print(format_packages([rec])[0], flush=True)
    return out


def run_table(exe, kinds, controllers, freqs, importers, scenario, timeout, env) -> dict:
    import jacobi_table as jt

    from nanopos.cosim.master import cosimulate
    from nanopos.cosim.ssp import COUPLING_SETS, coupling_plant_params, write_ssp

    data = jt.run(scenario, controllers, freqs, list(importers), timeout)
    sc, cases = jt.paper_cases(scenario, controllers, freqs)
    conns = [tuple(c) for c in sc.connections]
    by_id = {c.id: c for _, _, c in cases}
    h = sc.step
    with tempfile.TemporaryDirectory(prefix="nanopos_oms_table_") as tmp:
        for cell in data["cells"]:
            case = by_id[cell["case"]]
            n = int(round(case.t_stop / h))
            a = int(round(case.t_measure / h))
            for kind in kinds:
                d = kind_dir(kind)
                comps = {k: (d / f"{m}.fmu", dict(p)) for k, (m, p) in case.components.items()}
                ssp = write_ssp(
                    Path(tmp) / f"{case.id}_{kind}.ssp",
                    comps,
                    conns,
                    name="Table1",
                    step_size=h,
                    stop_time=case.t_stop,
                    parameter_sets={"jacobi": COUPLING_SETS["jacobi"]},
                )
                r = run_omsimulator(exe, ssp, case.t_stop, timeout, env)
                col = f"omsimulator_{kind}"
                res = r["result"]
                if res is None or not len(res["time"]) or res["time"][-1] < case.t_stop - h / 2:
                    cell[col] = {"error": f"exit {r['rc']}", "log": r["log"]}
                    continue
                # a complete result counts whatever the exit status: pythonfmu 0.7.0's binary
                # can abort at process exit after the work is done (docs/drop-in.md); kept in "rc"
                e = window_errors(res, h, a, n)
                e["rc"] = r["rc"]
                jac = dict(comps)
                jac["plant"] = (comps["plant"][0], coupling_plant_params("jacobi", comps["plant"][1]))
                jm = cosimulate(jac, conns, 0.0, case.t_stop, h, ["plant.y"], coupling="jacobi")
                e["max_dy_vs_jacobi_master_um"] = max_dy(res, h, jm["plant.y"])
                e["held_steps_s"] = r["held_steps_s"]
                e["wall_s"] = r["wall_s"]
                for k in ("max_error_um", "rms_error_um"):
                    e[k.replace("_error_um", "_ratio")] = e[k] / cell["gauss_seidel"][k]
                cell[col] = e
            print(format_row(cell, table_columns(importers, kinds)), flush=True)
    return data


def omsimulator_version(exe) -> str:
    p = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    return (p.stdout or p.stderr).strip().splitlines()[0] if (p.stdout or p.stderr).strip() else "?"


def main(argv=None) -> int:
    from nanopos.experiments.report import CONTROLLERS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--omsimulator", required=True, help="the OMSimulator program")
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "tracking.toml"))
    ap.add_argument("--out", default=str(ROOT / "results" / FILE))
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--controllers", nargs="+", default=CONTROLLERS)
    ap.add_argument("--freqs", nargs="+", type=int, default=[25, 50, 100, 200])
    ap.add_argument(
        "--importers",
        nargs="*",
        default=[],
        choices=["libcosim", "ecos"],
        help="also run these (as benchmarks/jacobi_table.py; default: none)",
    )
    ap.add_argument("--no-table", action="store_true", help="only the 8 packages as built")
    ap.add_argument("--timeout", type=float, default=900.0)
    a = ap.parse_args(argv)
    exe = shutil.which(a.omsimulator) or a.omsimulator
    if not (Path(exe).is_file() and os.access(exe, os.X_OK)):
        ap.error(f"--omsimulator {a.omsimulator!r}: not an executable file")
    import build_fmus

    build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    env = python_env() if "pythonfmu" in a.kinds else None
    data = {"generated_by": "python benchmarks/omsimulator_table.py", "omsimulator": omsimulator_version(exe)}
    print(f"OMSimulator: {data['omsimulator']}")
    data["packages"] = run_packages(exe, a.kinds, a.controllers, a.timeout, env)
    if not a.no_table:
        data["table"] = run_table(
            exe, a.kinds, a.controllers, a.freqs, a.importers, a.scenario, a.timeout, env
        )
        print("\nTable 1 (MAX / RMS of e [um], ratio to our Gauss-Seidel master):")
        for cell in data["table"]["cells"]:
            print(format_row(cell, table_columns(a.importers, a.kinds)))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=float) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
