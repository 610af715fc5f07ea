#!/usr/bin/env python3
"""Per-step cost of the native PiezoAxis model: callgrind instruction counts and wall time.

    python benchmarks/native_speed.py [--steps 20000] [--repeats 5] [--no-callgrind]

The shipped sources of ``build/fmus/native/PiezoAxis.fmu`` (``sources/``) are
compiled with -O2 into a small host that calls the model's ``do_step`` directly
(no FMI glue, no Python) on a recorded input (u of a 50 Hz triangle through the
inverse Bouc-Wen feedforward, clamped now and then).  Cases:

* constant h = 50 us;
* h with ulp-level jitter (what fmpy and fmusim pass: the step-size cache keeps
  the discretisation);
* h alternating by 1e-9 relative (beyond the cache's 1e-12 tolerance: ten
  complex exponentials at every step, the cost the cache avoids);
* constant h with sensor noise (numpy's generator: one PCG64 draw + ziggurat).

Printed per case: instructions per step counted by callgrind (valgrind
--tool=callgrind, only inside the stepping loop; deterministic, unlike times on
a shared machine) and the median wall time per step outside valgrind, and the
Python core ``PiezoAxisPlant.step`` on the same inputs.  Build the FMUs first
(``python build_fmus.py``).
"""

from __future__ import annotations

import argparse
import re
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from nanopos.control.feedforward import InverseBoucWen  # noqa: E402
from nanopos.physics.plant import PiezoAxisPlant  # noqa: E402

H = 5e-5

HOST = r"""
#define _POSIX_C_SOURCE 199309L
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
/* the measured region (callgrind --toggle-collect=run_steps) */
__attribute__((noinline)) int run_steps(void *m, const double *in, long n, int mode, const ModelLog *log,
                                        size_t o_u) {
    double t = 0.0;
    for (long k = 0; k < n; k++) {
        double h = 5e-5;
        if (mode == 1) h *= 1.0 + (double)((k % 5) - 2) * 2.2e-16;
        else if (mode == 2) h *= (k & 1) ? 1.0 + 1e-9 : 1.0;
        *(double *)((char *)m + o_u) = in[k];
        if (MODEL_INTERFACE.do_step(m, t, h, log)) return 5;
        t += h;
    }
    return 0;
}
int main(int argc, char **argv) {
    /* argv: input file, mode (0 constant, 1 jitter, 2 alternating), repeats, noise_std */
    FILE *f = fopen(argv[1], "rb"); int mode = atoi(argv[2]), reps = atoi(argv[3]);
    double noise = atof(argv[4]);
    fseek(f, 0, SEEK_END); long nb = ftell(f); fseek(f, 0, SEEK_SET);
    long n = nb / (long)sizeof(double); double *in = malloc(nb);
    if (fread(in, 1, nb, f) != (size_t)nb) return 3;
    fclose(f);
    ModelLog log = {sink, NULL};
    void *m = malloc(MODEL_INTERFACE.size);
    size_t o_u = off("u");
    for (int r = 0; r < reps; r++) {
        MODEL_INTERFACE.set_defaults(m);
        *(double *)((char *)m + off("noise_std")) = noise;
        if (MODEL_INTERFACE.initialize(m, 0.0, &log)) return 4;
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        int rc = run_steps(m, in, n, mode, &log, o_u);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        if (rc) return rc;
        printf("%.3f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)n);
    }
    free(m);
    free(in);
    return 0;
}
"""

CASES = [
    ("constant h", 0, 0.0),
    ("h with ulp jitter", 1, 0.0),
    ("h alternating 1e-9 (rebuild)", 2, 0.0),
    ("constant h, sensor noise", 0, 2e-4),
]


def triangle(t, f=50.0, A=10.0):
    ph = (f * t + 0.25) % 1.0
    return A * (4 * ph - 1) if ph < 0.5 else A * (3 - 4 * ph)


def inputs(steps):
    """u of a +/-10 um 50 Hz triangle through the inverse Bouc-Wen feedforward, with
    every 500th step a kick to +/-12 V (clamped by the plant)."""
    ff = InverseBoucWen()
    out = []
    for k in range(steps):
        u, _, _ = ff.command_apply(triangle(k * H))
        out.append(12.0 * (1 if (k // 500) % 2 else -1) if k % 500 == 0 else u)
    return out


def callgrind_ir(exe, args, tmp):
    out = tmp / "cg.out"
    subprocess.run(
        [
            "valgrind",
            "--tool=callgrind",
            f"--callgrind-out-file={out}",
            "--toggle-collect=run_steps",
            str(exe),
            *args,
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    for line in out.read_text().splitlines():
        m = re.match(r"(?:summary|totals):\s+(\d+)", line)
        if m:
            return int(m.group(1))
    raise RuntimeError("no totals in the callgrind output")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-callgrind", action="store_true")
    args = ap.parse_args(argv)
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        print("no C compiler")
        return 1
    use_cg = not args.no_callgrind and shutil.which("valgrind") is not None
    fmu = ROOT / "build" / "fmus" / "native" / "PiezoAxis.fmu"
    if not fmu.exists():
        print(f"{fmu} missing: run python build_fmus.py")
        return 1
    u = inputs(args.steps)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "src"
        src.mkdir()
        with zipfile.ZipFile(fmu) as z:
            for n in z.namelist():
                if n.startswith("sources/") and not n.endswith("/"):
                    (src / Path(n).name).write_bytes(z.read(n))
        (src / "host_main.c").write_text(HOST)
        exe = tmp / "host"
        subprocess.run(
            [cc, "-std=c99", "-O2", f"-I{src}", *map(str, sorted(src.glob("*.c"))), "-lm", "-o", str(exe)],
            check=True,
        )
        data = tmp / "u.bin"
        data.write_bytes(struct.pack(f"{len(u)}d", *u))
        print(f"native PiezoAxis do_step, {args.steps} steps per run (wall: median of {args.repeats} runs)")
        print(f"{'case':32s} {'instr/step':>11s} {'ns/step':>9s}")
        for label, mode, noise in CASES:
            run = subprocess.run(
                [str(exe), str(data), str(mode), str(args.repeats), repr(noise)],
                capture_output=True,
                text=True,
                check=True,
            )
            ns = statistics.median(float(x) for x in run.stdout.split())
            ir = (
                callgrind_ir(exe, [str(data), str(mode), "1", repr(noise)], tmp) / args.steps
                if use_cg
                else None
            )
            irs = "-" if ir is None else f"{ir:.0f}"
            print(f"{label:32s} {irs:>11s} {ns:9.1f}")
        times = []
        for _ in range(max(1, args.repeats // 2)):
            core = PiezoAxisPlant()
            step = core.step
            t0 = time.perf_counter()
            for uk in u:
                step(uk, 0.0, H)
            times.append((time.perf_counter() - t0) / len(u) * 1e9)
        print(f"{'Python core, constant h':32s} {'':>11s} {statistics.median(times):9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
