"""GFNTSMC repetitive control (rc_period, rc_gain, rc_lead, rc_order: control/gfntsmc.py,
the block "repetitive control") in the native twin (fmus/native/GfntsmcController/model.c).

* Closed loops against the pythonfmu twin at the bar of tests/native/test_native_smc.py and
  tests/native/test_native_gfntsmc_integral.py: y equal to 1e-9 um, every output to 1e-9 of its
  range.  Why that bar holds here too: the learning update is the same arithmetic in the
  same order (the taps are equal bit for bit, below), so the two twins differ only by what
  they differ by without it, the rounding of the observer's initialisation maths (~1e-14
  relative).  The table c integrates the error once per period, but through a contraction
  (|Q (1 - gamma z^m T)| < 1 where it learns, |Q| <= 1 where it does not), so that
  difference is carried, not amplified: measured over the 2000 steps of each case below,
  max |dy| 1.4e-14 to 1.1e-13 um and every output within 8e-15 to 1.4e-13 of its range.
  Each case also shows that the learning acts: the loop with rc_period = 0 differs from it
  by 0.27 to 2.4 um, far more than the bar.  (A learning loop that diverges, e.g. rc_order
  0 over 20 periods of 100 Hz, or delay_steps = 0 without feedforward at 200 Hz with
  rc_lead = 2, parts the twins exponentially from rounding on, like any unstable loop:
  such cases are not a test of the arithmetic and are left out.)
* The taps binom(2K, i) / 4^K against Python's rc_taps bit for bit for every K up to 128
  (binom(256, 128) ~ 5.8e75 is not exact in double: a Pascal triangle in double differs
  from Python's correctly rounded conversion in 145 of the 257 taps of K = 128, and 67
  binomials of K <= 128 are exact ties, rounded to even).
* Bad values: a period out of the table's range at initialisation (fmi2Error naming
  rc_period, its samples and the range; N rounded half to even at the ends of the range),
  out-of-range gains, leads and orders refused where they are set, and a new step size
  whose period does not fit refused (fmi2Discard) with the state untouched.
* FMU state: the tables are part of it (get, serialize, run on, restore: the same outputs).
* The shipped sources with a C host (no FMI, no Python) under -fsanitize=address,undefined
  and under valgrind: every rc design, ulp jitter of h, a change of h that changes N, a
  step size refused, a byte copy of the instance restored: clean.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from native_helpers import DISCARD, ERROR, OK, H, NativeLib, Raw, native_fmu, open_loop, python_fmu
from test_gfntsmc import triangle
from test_native_gfntsmc_integral import KI, STIFF
from test_native_smc import GF_OUT, NOISY, closed_loop, compare

from nanopos.control.gfntsmc import RC_DEFAULTS, RC_MAX, rc_taps
from nanopos.cosim.fmi_host import FmiError, FmuInstance

pytestmark = pytest.mark.fmu
GF = "GfntsmcController"


# ---- closed loops: native against pythonfmu ----------------------------------------------------
@pytest.mark.parametrize(
    "params,f,plant",
    [
        ({"rc_period": 1.0 / 50.0}, 50.0, NOISY),  # defaults: N = 400
        ({"rc_period": 1.0 / 200.0}, 200.0, NOISY),  # N = 100
        # K = 0 and 1 hardly filter: the learning then grows slowly at high frequencies
        # (|1 - gamma z^m T| > 1 there; measured |u| 4.2 -> 6.9 V over the five periods at K = 0;
        # 20 periods of 100 Hz run away, |u| to 80 V at K = 0 and 330 V at K = 1, gamma = 1.2,
        # and any rounding difference grows exponentially): five periods of 50 Hz, where it
        # stays small
        ({"rc_period": 1.0 / 50.0, "rc_order": 0}, 50.0, NOISY),  # no filter: one tap
        ({"rc_period": 1.0 / 50.0, "rc_order": 1, "rc_gain": 1.2}, 50.0, NOISY),
        ({"rc_period": 1.0 / 100.0, "rc_lead": 0}, 100.0, None),
        ({"rc_period": 1.0 / 100.0, "ki_e": KI, "ki2_e": 1e4}, 100.0, STIFF),
        ({"rc_period": 1.0 / 200.0, "feedforward": False}, 200.0, NOISY),
        (
            {"rc_period": 1.0 / 50.0, "design_modes": 2, "design_delay": 2, "rc_order": 16, "rc_lead": 5},
            50.0,
            None,
        ),
    ],
    ids=["50Hz", "200Hz", "K=0", "K=1", "m=0", "ki_e", "no-ff", "n=6"],
)
def test_repetitive_control_matches_the_twin(params, f, plant):
    rows_py, err_py = closed_loop(python_fmu(GF), params, 2000, f, GF_OUT, plant)
    rows_c, err_c = closed_loop(native_fmu(GF), params, 2000, f, GF_OUT, plant)
    assert err_py is None and err_c is None, (err_py, err_c)
    compare(rows_py, rows_c, GF_OUT)
    off, _ = closed_loop(native_fmu(GF), {**params, "rc_period": 0.0}, 2000, f, GF_OUT, plant)
    assert max(abs(a[0] - b[0]) for a, b in zip(off, rows_c, strict=True)) > 1e-4  # it acts


def test_repetitive_control_with_another_rate_matches_the_twin():
    """A third of the run at 1.25 h: N goes 200 -> 160 -> 200, each change restarts the
    tables (in both twins), and the slope (c[p+1] - c[p]) / h uses the step as run."""
    hs = lambda k: H if k < 600 or k >= 1200 else 1.25 * H  # noqa: E731
    params = {"rc_period": 1.0 / 100.0, "rc_order": 2}
    rows = [closed_loop(p(GF), params, 1800, 100.0, GF_OUT, NOISY, h_of=hs) for p in (python_fmu, native_fmu)]
    assert rows[0][1] is None and rows[1][1] is None, (rows[0][1], rows[1][1])
    compare(rows[0][0], rows[1][0], GF_OUT)
    # the restart shows: the same run with the tables kept would be another trajectory;
    # here it is the constant-rate run up to step 600 exactly and then departs from it
    const, _ = closed_loop(native_fmu(GF), params, 1800, 100.0, GF_OUT, NOISY)
    assert const[:600] == rows[1][0][:600]
    assert max(abs(a[0] - b[0]) for a, b in zip(const[600:], rows[1][0][600:], strict=True)) > 1e-4


def test_a_rate_whose_period_falls_between_samples_is_refused_alike():
    """At 1.2 h the 100 Hz period is 166.67 samples: both twins discard the step with the same
    message naming the nearest frequencies that have a table, and keep their state."""
    hs = lambda k: H if k < 600 else 1.2 * H  # noqa: E731
    params = {"rc_period": 1.0 / 100.0, "rc_order": 2}
    rows = [closed_loop(p(GF), params, 700, 100.0, GF_OUT, NOISY, h_of=hs) for p in (python_fmu, native_fmu)]
    for r in rows:
        assert r[1] is not None and r[1][0] == 600, r[1]
        assert "166.6667 samples" in r[1][1]
        assert "100.402 Hz (166 samples) or 99.8004 Hz (167 samples)" in r[1][1]
    compare(rows[0][0], rows[1][0], GF_OUT)


def test_ulp_jitter_of_h_gives_the_constant_step_run_bit_for_bit():
    """The host's h = t_{k+1} - t_k off by ulps is the design step exactly (stepsize.h),
    in the learning's slope (c[p+1] - c[p]) / h too: open loop (inputs independent of the
    outputs), the same outputs bit for bit."""

    def run(jitter):
        with FmuInstance(native_fmu(GF), "jitter", {"rc_period": 0.01}) as f:
            rows = []
            for k in range(900):
                yr, dyr = triangle(k * H, 100.0)
                f.set("y_ref", yr)
                f.set("dy_ref", dyr)
                f.set("y_s", (0.97 * yr + 0.05 * math.sin(2 * math.pi * 300.0 * k * H)) / 5.0)
                f.do_step(k * H, H * (1.0 + ((k % 5) - 2) * 2.2e-16) if jitter else H)
                rows.append([f.get(n) for n in GF_OUT])
        return rows

    assert run(True) == run(False)


# ---- the taps ---------------------------------------------------------------------------------
def test_pascal_triangle_in_double_would_not_do():
    """Why the native taps are built from exact integers: in double, the row 2K = 256 of
    Pascal's triangle is not Python's correctly rounded math.comb (so the test below can fail)."""
    row = [1.0]
    for _ in range(256):
        row = [1.0] + [row[i] + row[i + 1] for i in range(len(row) - 1)] + [1.0]
    assert sum(b / 4.0**128 != w for b, w in zip(row, rc_taps(128), strict=True)) > 100


def _ties(K: int) -> list[int]:
    """The i whose binom(2K, i) lies exactly half-way between two doubles."""
    out = []
    for i in range(2 * K + 1):
        b = math.comb(2 * K, i)
        s = b.bit_length() - 53
        if s > 0 and b & ((1 << s) - 1) == 1 << (s - 1):
            out.append(i)
    return out


def test_taps_bit_for_bit_with_rc_taps(host_plain):
    """Every order K = 0..128; 67 of those binomials are exact ties between two doubles
    (the first at K = 29), where only ties to even gives Python's value."""
    assert sum(len(_ties(K)) for K in range(129)) == 67 and _ties(30) == [25, 35]
    for K in range(129):
        run = subprocess.run(
            [str(host_plain), "taps", str(K)], capture_output=True, text=True, timeout=60, check=True
        )
        got = [float.fromhex(x) for x in run.stdout.split()]
        assert got == list(rc_taps(K)), K


# ---- bad values -------------------------------------------------------------------------------
def _init_error(fmu, params) -> str:
    with pytest.raises(FmiError) as exc:
        FmuInstance(fmu, "bad", params)
    return str(exc.value)


LO_DEFAULT = RC_DEFAULTS["rc_lead"] + 2 * RC_DEFAULTS["rc_order"] + 2  # shortest period at the defaults


@pytest.mark.parametrize(
    "params,samples,lo",
    [
        ({"rc_period": 1.0}, 20000, LO_DEFAULT),  # too long for the table
        ({"rc_period": 1.0 / 200.0, "rc_order": 128, "rc_lead": 2}, 100, 260),  # too short for the filter
        ({"rc_period": 259 * H, "rc_order": 128, "rc_lead": 2}, 259, 260),  # one sample short
        ({"rc_period": (RC_MAX + 1) * H}, RC_MAX + 1, LO_DEFAULT),  # one sample long
    ],
    ids=["1s", "K=128@200Hz", "lo-1", "max+1"],
)
def test_a_period_out_of_range_is_an_error_at_initialisation(params, samples, lo):
    for fmu in (native_fmu(GF), python_fmu(GF)):  # the oracle refuses it too
        msg = _init_error(fmu, params)
        assert f"rc_period = {params['rc_period']!r} s is {samples} samples of h = 5e-05 s" in msg, msg
        assert f"= {lo} to {RC_MAX} samples" in msg, msg


def _half_period(k: int) -> float:
    """A period whose quotient by H is exactly k + 1/2 in double."""
    for j in range(1000):
        p = (k + 0.5) * H * (1.0 + j * 2.2e-16)
        if p / H == k + 0.5:
            return p
    raise AssertionError(f"no period with {k}.5 samples")


@pytest.mark.parametrize("k", [259, 2666, RC_MAX - 1])
def test_a_period_between_two_samples_is_an_error_naming_the_nearest(k):
    """k + 1/2 samples (the ends of the range included): both twins refuse it at
    initialisation with the same text, naming the two nearest frequencies with a table."""
    p = {"rc_period": _half_period(k), "rc_order": 128}
    msgs = [_init_error(fmu, p) for fmu in (native_fmu(GF), python_fmu(GF))]
    near = f"nearest: {1.0 / (k * H):.6g} Hz ({k} samples) or {1.0 / ((k + 1) * H):.6g} Hz ({k + 1} samples)"
    for msg in msgs:
        assert f"is {k}.5000 samples of h = 5e-05 s" in msg and near in msg, msg
    same = [re.search(r"parameter rc_period = .*? samples\)", m).group(0) for m in msgs]
    assert same[0] == same[1], same  # one text in both kinds


@pytest.mark.parametrize(
    "name,value",
    [
        ("rc_gain", 0.0),
        ("rc_gain", 2.0),
        ("rc_lead", -1),
        ("rc_lead", 65),
        ("rc_order", 129),
        ("rc_order", -1),
        ("rc_period", -0.01),
        ("rc_period", 11.0),
    ],
)
def test_out_of_range_values_are_refused_where_set(name, value):
    raw = Raw(NativeLib(native_fmu(GF)))
    try:
        assert raw.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK
        assert raw.EnterInitializationMode() == OK
        assert raw.set_param(name, value) == ERROR
        call = "fmi2SetInteger" if isinstance(value, int) else "fmi2SetReal"
        assert raw.last().startswith(f"{call}: parameter {name} = {value!r}"), raw.last()
    finally:
        raw.free()
    # and the pythonfmu twin refuses it too (at set or at initialisation)
    with pytest.raises(FmiError) as exc:
        FmuInstance(python_fmu(GF), "bad", {name: value})
    assert name in str(exc.value)


@pytest.mark.parametrize(
    "name,value",
    [
        ("rc_gain", 0.0),
        ("rc_gain", 2.0),
        ("rc_gain", math.nan),
        ("rc_lead", -1),
        ("rc_lead", 65),
        ("rc_order", 129),
        ("rc_order", -1),
        ("rc_period", -0.01),
        ("rc_period", math.inf),
    ],
)
def test_the_declared_checks_refuse_them_with_the_cores_message(host_plain, name, value):
    """Driven without the glue's state machine (model.h directly), the declared checks
    (vt_check_parameters, generated from the declaration the core applies too) refuse the
    same values with the Python core's own message."""
    from nanopos.control.gfntsmc import Gfntsmc

    with pytest.raises(ValueError) as exc:
        Gfntsmc(**{name: value})
    run = subprocess.run(
        [str(host_plain), "init", name, repr(value)], capture_output=True, text=True, timeout=60, check=True
    )
    assert run.stdout.strip() == f"2 invalid parameters: {exc.value}"


def test_a_step_size_whose_period_does_not_fit_is_discarded_state_untouched():
    """h = 1e-6 s makes rc_period = 0.02 s 20000 samples: fmi2Discard naming rc_period and
    the samples, the instance as before (restored, the run goes on as if the step had not
    been tried)."""
    lib = NativeLib(native_fmu(GF))

    def run(refuse_at):
        raw = Raw(lib)
        raw.start({"rc_period": 0.02})
        out = []
        try:
            for k in range(900):
                yr, dyr = triangle(k * H, 50.0)
                raw.set_real(y_ref=yr, dy_ref=dyr, y_s=(yr + 0.05 * math.sin(0.01 * k)) / 5.0)
                if k == refuse_at:
                    st = raw.get_state()
                    assert raw.DoStep(k * H, 1e-6, 1) == DISCARD
                    msg = raw.messages()
                    assert "rc_period = 0.02 s is 20000 samples of h = 1e-06 s" in msg, msg
                    assert raw.SetFMUstate(st) == OK
                    assert raw.free_state(st) == OK
                assert raw.DoStep(k * H, H, 1) == OK, raw.messages()
                out.append(raw.get_real("u", "ds_last")[1])
        finally:
            raw.free()
        return out

    assert run(refuse_at=500) == run(refuse_at=-1)


# ---- FMU state ----------------------------------------------------------------------------------
def test_fmu_state_round_trip_carries_the_tables():
    """get and serialize the state mid-run (after the learning has filled the table), run
    on, restore it (deserialised), run again: the same outputs bit for bit; the learned
    table shapes them (rc_period = 0 gives other outputs)."""

    def session(params, restore):
        with FmuInstance(native_fmu(GF), "state", params) as f:

            def run(k0, steps):  # a sensor with a periodic error
                return open_loop(
                    f,
                    k0,
                    steps,
                    100.0,
                    lambda k, yr: (yr + 0.05 * math.sin(2 * math.pi * 300.0 * k * H)) / 5.0,
                    GF_OUT,
                )

            run(0, 700)  # 3.5 periods of N = 200
            fmu = f.fmu
            st = fmu.getFMUstate()
            blob = fmu.serializeFMUstate(st)
            fmu.freeFMUstate(st)
            first = run(700, 300)
            if not restore:
                return first, None, blob
            st2 = fmu.deSerializeFMUstate(blob)
            fmu.setFMUstate(st2)
            fmu.freeFMUstate(st2)
            again = run(700, 300)
            return first, again, blob

    params = {"rc_period": 0.01, "rc_order": 3}
    first, again, blob = session(params, True)
    assert first == again
    assert len(blob) > 2 * RC_MAX * 8  # both tables travel with the state
    off, _, _ = session({**params, "rc_period": 0.0}, False)
    assert max(abs(a[0] - b[0]) for a, b in zip(first, off, strict=True)) > 1e-3


def test_in_memory_fmu_state_restores_the_tables():
    with FmuInstance(native_fmu(GF), "state", {"rc_period": 0.005}) as f:

        def run(k0, steps):
            return open_loop(f, k0, steps, 200.0, lambda k, yr: 0.98 * yr / 5.0, ["u"])

        run(0, 450)
        st = f.fmu.getFMUstate()
        first = run(450, 250)
        f.fmu.setFMUstate(st)
        again = run(450, 250)
        f.fmu.freeFMUstate(st)
    assert first == again


# ---- the shipped sources under the sanitizers and valgrind ----------------------------------------
HOST_C = r"""
/* C host of the repetitive-control tests (tests/native/test_native_gfntsmc_rc.py): the model
 * contract called directly, model.c included for its internals.
 *   host taps K   prints w_0..w_2K of rc_binomial_taps (C99 %a, exact)
 *   host init NAME VALUE   sets one parameter, applies the declared checks, initialises,
 *                 prints the answer and message
 *   host loops    closes the loop over a crude plant (one 716 Hz mode, one sample of delay)
 *                 for every design below: ulp jitter of h, h -> 1.25 h (N changes, the tables
 *                 restart), a step size whose N does not fit (discarded, the instance
 *                 unchanged byte for byte), bad step sizes, a byte copy of the instance
 *                 restored (the same commands again); checks that smc_step_size named the
 *                 step smc_step ran.  Exit status 0 and "ran to the end" per design. */
#include <stdlib.h>
#include "model.c"
#include "vartable.h"

static char last_msg[600];
static void sink(void *ctx, int level, const char *message)
{ (void)ctx; (void)level; snprintf(last_msg, sizeof last_msg, "%s", message); }

static void set(void *m, const char *name, double v)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++)
        if (strcmp(MODEL_VARS[i].name, name) == 0) {
            if (MODEL_VARS[i].type == VT_REAL) *(double *)((char *)m + MODEL_VARS[i].offset) = v;
            else *(int *)((char *)m + MODEL_VARS[i].offset) = (int)v;
            return;
        }
    fprintf(stderr, "no variable %s\n", name);
    exit(3);
}

typedef struct { const char *name; double value; } Param;
typedef struct { double x1, x2, u_prev; } Plant;

static void plant_step(Plant *p, double u, double h)
{
    const double w = 2.0 * 3.141592653589793 * 716.0;
    u = u > 10.0 ? 10.0 : (u < -10.0 ? -10.0 : u);
    double x2n = p->x2 + h * (w * w * (3.2 * p->u_prev - p->x1) - 2.0 * 0.02 * w * p->x2);
    p->x1 += h * x2n;
    p->x2 = x2n;
    p->u_prev = u;
}

/* step k: ulp jitter of the design step for the first 2000 steps, then 1.25 times it (every
 * design's period is a whole number of both steps) */
static double h_of(int k)
{
    const double h0 = 5e-5;
    return k < 2000 ? h0 * (1.0 + ((k % 5) - 2) * 2.2e-16) : 1.25 * h0;
}

static void inputs(GfntsmcController *g, const Plant *p, double t)
{
    double c = fmod(100.0 * t + 0.25, 1.0);
    g->v.y_ref = c < 0.5 ? 10.0 * (4.0 * c - 1.0) : 10.0 * (3.0 - 4.0 * c);
    g->v.dy_ref = c < 0.5 ? 4000.0 : -4000.0;
    g->v.y_s = p->x1 / 5.0;
}

static int loops(void)
{
    static const Param DESIGNS[][6] = {
        {{"rc_period", 0.01}, {NULL, 0}},
        {{"rc_period", 0.02}, {"rc_order", 128}, {"rc_lead", 32}, {NULL, 0}},
        {{"rc_period", 0.005}, {"rc_order", 0}, {"rc_lead", 0}, {"ki_e", 600.0}, {NULL, 0}},
        {{"rc_period", 0.32}, {"rc_order", 1}, {NULL, 0}},
        {{"rc_period", 0.01}, {"feedforward", 0}, {"rc_gain", 1.5}, {"rc_order", 6}, {NULL, 0}},
    };
    ModelLog log = {sink, NULL};
    const size_t size = MODEL_INTERFACE.size;
    GfntsmcController *g = malloc(size), *before = malloc(size), *saved = malloc(size);
    double *u_first = malloc(200 * sizeof(double));
    int status = 0;
    if (!g || !before || !saved || !u_first) { status = 4; goto out; }
    for (size_t d = 0; d < sizeof DESIGNS / sizeof DESIGNS[0]; d++) {
        MODEL_INTERFACE.set_defaults(g);
        for (const Param *p = DESIGNS[d]; p->name; p++) set(g, p->name, p->value);
        if (MODEL_INTERFACE.initialize(g, 0.0, &log) != MODEL_OK) {
            printf("design %d: initialize failed: %s\n", (int)d, last_msg);
            { status = 1; goto out; }
        }
        const double h0 = 5e-5;
        const int n0 = g->rc_n;
        Plant pl = {0.0, 0.0, 0.0}, pl_saved = pl;
        double t = 0.0, t_saved = 0.0;
        int k;
        for (k = 0; k < 4000; k++) {
            double h = h_of(k);
            inputs(g, &pl, t);
            if (k == 1000 || k == 1001) {  /* bad step sizes, and one whose N does not fit */
                memcpy(before, g, size);
                int r0 = MODEL_INTERFACE.do_step(g, t, k == 1000 ? 0.0 : NAN, &log);
                int r1 = MODEL_INTERFACE.do_step(g, t, 1e-7, &log);
                if (r0 != MODEL_DISCARD || r1 != MODEL_DISCARD || memcmp(before, g, size) != 0 ||
                    (k == 1001 && !strstr(last_msg, "rc_period"))) {
                    printf("design %d: a refused step changed the instance (%d %d) %s\n", (int)d, r0, r1,
                           last_msg);
                    { status = 1; goto out; }
                }
            }
            if (k == 1500) { memcpy(saved, g, size); pl_saved = pl; t_saved = t; }
            const double hs = smc_step_size(&g->smc, h);
            int rc = MODEL_INTERFACE.do_step(g, t, h, &log);
            if (rc != MODEL_OK) {
                printf("design %d: step %d failed: %s\n", (int)d, k, last_msg);
                { status = 1; goto out; }
            }
            if (g->smc.h != hs || !isfinite(g->v.u)) {
                printf("design %d: step %d ran h = %.17g, smc_step_size said %.17g (u = %g)\n", (int)d, k,
                       g->smc.h, hs, g->v.u);
                { status = 1; goto out; }
            }
            if (k >= 1500 && k < 1700) u_first[k - 1500] = g->v.u;
            if (k == 1699) {  /* the byte copy back: the same 200 commands again */
                memcpy(g, saved, size);
                pl = pl_saved;
                t = t_saved;
                for (int i = 0; i < 200; i++) {
                    const double hi = h_of(1500 + i);
                    inputs(g, &pl, t);
                    if (MODEL_INTERFACE.do_step(g, t, hi, &log) != MODEL_OK || g->v.u != u_first[i]) {
                        printf("design %d: the restored copy differs at %d\n", (int)d, i);
                        { status = 1; goto out; }
                    }
                    plant_step(&pl, g->v.u, hi);
                    t += hi;
                }
                continue;  /* at k = 1699 + 1 as before */
            }
            plant_step(&pl, g->v.u, h);
            t += h;
        }
        int n1 = (int)nearbyint(g->v.rc_period / (1.25 * h0));
        if (g->rc_n != n1 || n0 == n1) {
            printf("design %d: N = %d after the change of h, expected %d (was %d)\n", (int)d, g->rc_n, n1,
                   n0);
            { status = 1; goto out; }
        }
        printf("design %d: N %d -> %d, %d steps, ran to the end\n", (int)d, n0, n1, k);
    }
out:
    fflush(stdout);
    free(g); free(before); free(saved); free(u_first);
    return status;
}

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "taps") == 0) {
        int K = atoi(argv[2]);
        double w[RC_TAPS];
        if (K < 0 || K > RC_ORDER_MAX) return 2;
        rc_binomial_taps(K, w);
        for (int i = 0; i <= 2 * K; i++) printf("%a\n", w[i]);
        return 0;
    }
    if (argc == 2 && strcmp(argv[1], "loops") == 0) return loops();
    if (argc == 4 && strcmp(argv[1], "init") == 0) {  /* one parameter set, then initialize */
        static union { double d; char bytes[sizeof(GfntsmcController)]; } store;
        ModelLog log = {sink, NULL};
        MODEL_INTERFACE.set_defaults(store.bytes);
        set(store.bytes, argv[2], strtod(argv[3], NULL));
        char why[512];
        if (vt_check_parameters(store.bytes, why, sizeof why) != NULL) {  /* the declared checks */
            printf("%d invalid parameters: %s\n", MODEL_ERROR, why);
            return 0;
        }
        int rc = MODEL_INTERFACE.initialize(store.bytes, 0.0, &log);
        printf("%d %s\n", rc, rc == MODEL_OK ? "" : last_msg);
        return 0;
    }
    return 2;
}
"""


def _host(tmp_path_factory, name, flags):
    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    d = tmp_path_factory.mktemp(name)
    src = d / "sources"
    src.mkdir()
    with zipfile.ZipFile(native_fmu(GF)) as z:
        for n in z.namelist():
            if n.startswith("sources/") and not n.endswith("/"):
                (src / Path(n).name).write_bytes(z.read(n))
    host = d / "host.c"
    host.write_text(HOST_C)
    exe = d / "host"
    c_files = [str(p) for p in sorted(src.glob("*.c")) if p.name != "model.c"]
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            *flags,
            f"-I{src}",
            *c_files,
            str(host),
            "-lm",
            "-o",
            str(exe),
        ],
        check=True,
    )
    return exe


@pytest.fixture(scope="module")
def host_plain(tmp_path_factory):
    return _host(tmp_path_factory, "rc_plain", ["-O2", "-g"])


def _check_loops(run):
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.count("ran to the end") == 5, run.stdout


def test_rc_loops_under_address_and_undefined_sanitizers(tmp_path_factory):
    exe = _host(
        tmp_path_factory,
        "rc_san",
        ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"],
    )
    run = subprocess.run([str(exe), "loops"], capture_output=True, text=True, timeout=300)
    _check_loops(run)
    assert "runtime error" not in run.stderr and "Sanitizer" not in run.stderr, run.stderr


def test_rc_loops_under_valgrind(host_plain):
    vg = shutil.which("valgrind")
    if vg is None:
        pytest.skip("valgrind not installed")
    run = subprocess.run(
        [vg, "-q", "--error-exitcode=9", "--leak-check=full", str(host_plain), "loops"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    _check_loops(run)
    assert run.stderr == "", run.stderr


# ---- the bench at 150 Hz ----------------------------------------------------------------------
def test_bench_at_150_hz_stays_bounded_in_the_native_twin():
    """The case of tests/control/test_repetitive_control.py (law 1.36 um RMS; the default
    learning converges to 0.14-0.15 um, rc_lead 2 ran away to 60 um), run by the native FMU."""
    from test_repetitive_control import N150, bench_150_error, rms_last

    def run(**params):
        with FmuInstance(native_fmu(GF), "bench150", params) as fmu:
            k = [0]

            def step(yr, dyr, ys):
                for name, v in (("y_ref", yr), ("dy_ref", dyr), ("y_s", ys)):
                    fmu.set(name, v)
                fmu.do_step(k[0] * H, H)
                k[0] += 1
                return fmu.get("u")

            return rms_last(bench_150_error(step, 1))

    law = run(rc_period=0.0)
    assert 1.2 < law < 1.5
    assert run(rc_period=N150 * H) < 0.25 * law
    assert run(rc_period=N150 * H, rc_lead=2) > 10.0 * law
