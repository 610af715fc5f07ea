#!/usr/bin/env python3
"""Per-step cost of the native sliding-mode controllers (fmus/native) beside their Python cores.

    python benchmarks/native_smc_speed.py [--steps 20000] [--repeats 5]

For each design (GFNTSMC tuned, LHOSMC tuned, GFNTSMC n = 6 with a 4th-order inverse
filter) an input sequence (y_ref, dy_ref, y_s) is recorded from a closed loop of the
Python core with the Python plant (50 Hz triangle), then replayed:

* **C model**: the shipped sources of the native FMU (``build/fmus/native/<Model>.fmu``,
  ``sources/``) compiled with -O2 into a small host that calls the model's ``do_step``
  directly (no FMI calls, no Python): ns per step, the best of the repeats (the machine is
  shared: the least disturbed run is the closest to the cost), with
  - a constant h,
  - h with ulp-level jitter (what fmpy and fmusim pass: the step-size cache keeps the design),
  - h alternating by 1e-9 relative (beyond the cache's 1e-12 tolerance: a rebuild of the
    observer and the inverse filter at every step, the cost the cache avoids);
* **Python core**: ``Gfntsmc.step`` / ``Lhosmc.step`` on the same inputs, constant h.

Build the FMUs first (``python build_fmus.py``).  The machine is shared: read the ratios.
"""

from __future__ import annotations

import argparse
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests" / "helpers"))

from nanopos.control.gfntsmc import Gfntsmc  # noqa: E402
from nanopos.control.lhosmc import Lhosmc  # noqa: E402
from nanopos.physics.plant import PiezoAxisPlant  # noqa: E402

H = 5e-5

HOST = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "model.h"
#include "vartable.h"
extern const ModelInterface MODEL_INTERFACE;
static void sink(void *c, int l, const char *m) { (void)c; (void)l; fprintf(stderr, "%s\n", m); }
static size_t off(const char *n) {
    for (size_t i = 0; i < MODEL_N_VARS; i++) if (!strcmp(MODEL_VARS[i].name, n)) return MODEL_VARS[i].offset;
    fprintf(stderr, "no %s\n", n); exit(2);
}
int main(int argc, char **argv) {
    /* argv: input file, mode (0 constant, 1 jitter, 2 alternating), repeats, then name=value */
    FILE *f = fopen(argv[1], "rb"); int mode = atoi(argv[2]), reps = atoi(argv[3]);
    fseek(f, 0, SEEK_END); long nb = ftell(f); fseek(f, 0, SEEK_SET);
    long n = nb / (3 * sizeof(double)); double *in = malloc(nb);
    if (fread(in, 1, nb, f) != (size_t)nb) return 3;
    fclose(f);
    ModelLog log = {sink, NULL};
    void *m = malloc(MODEL_INTERFACE.size);
    size_t o_yr = off("y_ref"), o_dy = off("dy_ref"), o_ys = off("y_s");
    for (int r = 0; r < reps; r++) {
        MODEL_INTERFACE.set_defaults(m);
        for (int a = 4; a < argc; a++) {
            char name[64]; double v; const char *eq = strchr(argv[a], '=');
            snprintf(name, sizeof name, "%.*s", (int)(eq - argv[a]), argv[a]); v = atof(eq + 1);
            for (size_t i = 0; i < MODEL_N_VARS; i++) if (!strcmp(MODEL_VARS[i].name, name)) {
                if (MODEL_VARS[i].type == VT_REAL) *(double *)((char *)m + MODEL_VARS[i].offset) = v;
                else *(int *)((char *)m + MODEL_VARS[i].offset) = (int)v;
            }
        }
        if (MODEL_INTERFACE.initialize(m, 0.0, &log)) return 4;
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        double t = 0.0;
        for (long k = 0; k < n; k++) {
            double h = 5e-5;
            if (mode == 1) h *= 1.0 + (double)((k % 5) - 2) * 2.2e-16;
            else if (mode == 2) h *= (k & 1) ? 1.0 + 1e-9 : 1.0;
            *(double *)((char *)m + o_yr) = in[3 * k];
            *(double *)((char *)m + o_dy) = in[3 * k + 1];
            *(double *)((char *)m + o_ys) = in[3 * k + 2];
            if (MODEL_INTERFACE.do_step(m, t, h, &log)) return 5;
            t += h;
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)n);
    }
    return 0;
}
"""

DESIGNS = [
    ("GFNTSMC tuned (n = 2)", "GfntsmcController", Gfntsmc, {}),
    ("LHOSMC tuned (n = 2)", "LhosmcController", Lhosmc, {}),
    (
        "GFNTSMC n = 6 (2 modes + Pade, 1/B~ order 4)",
        "GfntsmcController",
        Gfntsmc,
        {"design_modes": 2, "design_delay": 2, "delay_steps": 0},
    ),
]


def triangle(t, f, A=10.0):
    ph = (f * t + 0.25) % 1.0
    if ph < 0.5:
        return A * (4 * ph - 1), 4 * A * f
    return A * (3 - 4 * ph), -4 * A * f


def record(cls, params, steps):
    core = cls.from_params(**params)
    pl = PiezoAxisPlant()
    rows = []
    for k in range(steps):
        yr, dyr = triangle(k * H, 50.0)
        rows.append((yr, dyr, pl.y_s))
        pl.step(core.step(yr, dyr, pl.y_s, H), 0.0, H)
    return rows


def python_ns(cls, params, rows, repeats):
    out = []
    for _ in range(repeats):
        core = cls.from_params(**params)
        step = core.step
        t0 = time.perf_counter()
        for yr, dyr, ys in rows:
            step(yr, dyr, ys, H)
        out.append((time.perf_counter() - t0) / len(rows) * 1e9)
    return min(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        print("no C compiler")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        hosts = {}
        for model in ("GfntsmcController", "LhosmcController"):
            fmu = ROOT / "build" / "fmus" / "native" / f"{model}.fmu"
            if not fmu.exists():
                print(f"{fmu} missing: run python build_fmus.py")
                return 1
            src = tmp / model
            src.mkdir()
            with zipfile.ZipFile(fmu) as z:
                for n in z.namelist():
                    if n.startswith("sources/") and not n.endswith("/"):
                        (src / Path(n).name).write_bytes(z.read(n))
            (src / "host_main.c").write_text(HOST)
            exe = tmp / f"host_{model}"
            subprocess.run(
                [
                    cc,
                    "-std=c99",
                    "-O2",
                    f"-I{src}",
                    *map(str, sorted(src.glob("*.c"))),
                    "-lm",
                    "-o",
                    str(exe),
                ],
                check=True,
            )
            hosts[model] = exe
        print(
            f"{args.steps} steps per run, best of {args.repeats} runs (a shared machine: the least disturbed), ns per step"
        )
        print(
            f"{'design':48s} {'C const h':>10s} {'C jitter':>10s} {'C rebuild':>10s} "
            f"{'Python':>10s} {'Py/C':>6s} {'rebuild/const':>13s}"
        )
        for label, model, cls, params in DESIGNS:
            rows = record(cls, params, args.steps)
            data = tmp / "inputs.bin"
            data.write_bytes(b"".join(struct.pack("3d", *r) for r in rows))
            kv = [f"{k}={float(v)!r}" for k, v in params.items()]
            c = []
            for mode in (0, 1, 2):
                run = subprocess.run(
                    [str(hosts[model]), str(data), str(mode), str(args.repeats), *kv],
                    capture_output=True,
                    text=True,
                    check=True,
                )
                c.append(min(float(x) for x in run.stdout.split()))
            py = python_ns(cls, params, rows, max(1, args.repeats // 2))
            print(
                f"{label:48s} {c[0]:10.1f} {c[1]:10.1f} {c[2]:10.1f} {py:10.1f} {py / c[0]:6.0f} "
                f"{c[2] / c[0]:13.0f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
