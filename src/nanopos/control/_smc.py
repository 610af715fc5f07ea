"""What the two sliding-mode controllers (GFNTSMC, LHOSMC) share: the design
model, the phase-variable observer, the stable inversion of B, the inverse
Bouc-Wen feedforward, the sampled-data step, state, the linear model for the
analysis module and the divergence guard.  The sliding law itself is the
subclass's ``_law``.

One step (samples at t_k, command held over [t_k, t_k + h])::

    y = sensor_gain * y_s                                   [um]
    xi_f = xi_p + M (y - C xi_p)                            Kalman measurement update
    z~ = xi_f[:n]                 (delay_steps = 0)         phase variables at t_k
       = (F xi_f)[:n]             (delay_steps = 1)         one-step prediction, t_{k+1}
    V~ = law(z~ - y_d~, z~) - w^                            Eq. 13-14 (+ disturbance estimate)
    H* = V~ / B~  (InverseFilter)                           stable inversion, Eq. 19
    u  = InverseBoucWen.command(H*)   (feedforward on)      solves d*u - h(u) = H*
       = H* / d                       (feedforward off)
    xi_p <- F xi_f + G V~_applied

``H*`` is the whole drive of the linear part (the law contains
``sum a_k y^(k)``), so the inverse Bouc-Wen only removes the hysteresis:
``u = (H* + h)/d = u_ff + u_fb`` with ``u_ff = (y_d + h)/d`` (Eq. 4) and
``u_fb = (H* - y_d)/d``: the drive is counted once.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics.hysteresis import BoucWenParams
from ..physics.params import BW_DEFAULTS, finite, merge_params  # noqa: F401 - BW_DEFAULTS re-exported
from .feedforward import InverseBoucWen
from .observer import DesignModel, InverseFilter, PhaseObserver
from .stepsize import MAX_STEPS, MIN_SAMPLE_FRACTION, STEP_RTOL

H_BOUND = 1e6  # um: |H*| beyond this (1 m; the stroke is 40 um) is divergence
S_BOUND = 1e100  # |s_j|, |z~_k| beyond this is divergence (and would overflow the powers)


def num(name: str, v, lo: float | None = None, strict: bool = True) -> float:
    """:func:`finite` with a strict lower bound by default."""
    return finite(name, v, lo, lo_strict=strict)


def integer(name: str, v) -> int:
    if isinstance(v, bool) or not float(v).is_integer():
        raise ValueError(f"parameter {name} = {v!r} must be an integer")
    return int(v)


def odd(name: str, v) -> int:
    i = integer(name, v)
    if i <= 0 or i % 2 == 0:
        raise ValueError(f"parameter {name} = {v!r} must be a positive odd integer")
    return i


merge = merge_params


def _matvec(rows, x, g=None, v=0.0):
    """``rows @ x (+ g*v)`` on Python lists (allocation of the result only)."""
    out = []
    for i, row in enumerate(rows):
        acc = g[i] * v if g is not None else 0.0
        for a, b in zip(row, x):  # noqa: B905 - equal lengths by construction
            acc += a * b
        out.append(acc)
    return out


def lit(x) -> str:
    """Exact source literal of a finite float (``repr`` round-trips)."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"coefficient {x!r} is not finite")
    return repr(x)


def affine(row, names, first: str | None = None) -> str:
    """Source of ``first + row[0]*names[0] + row[1]*names[1] + ...``, summed left to right
    as ``_matvec`` does, with exactly-zero coefficients left out and coefficients 1.0
    written as the variable itself.  Equal to ``_matvec``'s sum (up to the sign of an
    exact zero: ``acc + 0.0*x == acc`` for finite x)."""
    terms = [] if first is None else [first]
    for c, nm in zip(row, names, strict=True):
        c = float(c)
        if c == 0.0:
            continue
        terms.append(nm if c == 1.0 else f"{lit(c)}*{nm}")
    return " + ".join(terms) if terms else "0.0"


_COMPILED: dict = {}


def compile_function(src: str, name: str, env: dict | None = None):
    """Compile generated straight-line source and return the function ``name`` (cached by
    source: the generated functions keep no state, instances with equal parameters share them)."""
    key = (src, name, tuple(sorted((env or {}).items())))
    fn = _COMPILED.get(key)
    if fn is None:
        ns = dict(env or {})
        exec(compile(src, f"<nanopos generated {name}>", "exec"), ns)  # noqa: S102 - our own source
        if len(_COMPILED) > 512:
            _COMPILED.clear()
        fn = _COMPILED[key] = ns[name]
    return fn


def observer_kernels(F, G, C, M, n: int, delay_steps: int):
    """Straight-line versions of the observer arithmetic of ``SmcBase.step``.

    ``pre(xi, y) -> (xf, z)``: the measurement update ``xf = xi + M (y - C xi)`` and the
    phase variables the law uses (``(F xf)[:n]`` with the one-step prediction, else
    ``xf[:n]``); ``post(xf, V) -> F xf + G V``.  Same operations in the same order as the
    list loops they replace (coefficients as exact literals)."""
    N = len(G)
    xs = [f"x{i}" for i in range(N)]
    fs = [f"f{i}" for i in range(N)]
    unpack_x = ", ".join(xs) + ("," if N == 1 else "") + " = xi"
    unpack_f = ", ".join(fs) + ("," if N == 1 else "") + " = xf"
    innov = "y"
    for c, nm in zip(C, xs, strict=True):
        c = float(c)
        if c != 0.0:
            innov += f" - {nm}" if c == 1.0 else f" - {lit(c)}*{nm}"
    lines = ["def pre(xi, y):", f"    {unpack_x}", f"    innov = {innov}"]
    lines += [f"    f{i} = x{i} + {lit(M[i])}*innov" for i in range(N)]
    if delay_steps:
        z = ", ".join(affine(F[i], fs) for i in range(n))
    else:
        z = ", ".join(fs[:n])
    lines += [f"    return [{', '.join(fs)}], [{z}]", ""]
    lines += ["def post(xf, V):", f"    {unpack_f}"]
    rows = []
    for i in range(N):
        g = float(G[i])
        first = None if g == 0.0 else ("V" if g == 1.0 else f"{lit(g)}*V")
        rows.append(affine(F[i], fs, first))
    lines += [f"    return [{', '.join(rows)}]", ""]
    src = "\n".join(lines)
    return compile_function(src, "pre"), compile_function(src, "post")


def filter_kernel(Phi, Gam, Cbar, Dbar: float):
    """``filt(x, V) -> (H, Phi x + Gam V)`` with ``H = Dbar V + Cbar x`` (straight line)."""
    m = len(Gam)
    xs = [f"x{i}" for i in range(m)]
    unpack = ", ".join(xs) + ("," if m == 1 else "") + " = x"
    d = float(Dbar)
    H = affine(Cbar, xs, None if d == 0.0 else ("V" if d == 1.0 else f"{lit(d)}*V"))
    rows = []
    for i in range(m):
        g = float(Gam[i])
        rows.append(affine(Phi[i], xs, None if g == 0.0 else ("V" if g == 1.0 else f"{lit(g)}*V")))
    src = "\n".join(["def filt(x, V):", f"    {unpack}", f"    return {H}, [{', '.join(rows)}]", ""])
    return compile_function(src, "filt")


def step_kernel(F, G, C, M, n: int, delay_steps: int, h: float, filt: tuple | None, btil0: float):
    """Source-generated ``SmcBase.step`` for one step size: the same operations in the same
    order as ``SmcBase.step`` with the observer (and inverse-filter) arithmetic written out
    on locals (``observer_kernels``, ``filter_kernel``), so one call does the whole step
    but the law and the inverse Bouc-Wen.  ``filt``: ``(Phi, Gam, Cbar, Dbar)`` or None
    (then ``Dbar`` is its only entry's gain: ``(None, None, None, Dbar)``)."""
    N = len(G)
    xs = [f"x{i}" for i in range(N)]
    fs = [f"f{i}" for i in range(N)]
    innov = "y"
    for c, nm in zip(C, xs, strict=True):
        c = float(c)
        if c != 0.0:
            innov += f" - {nm}" if c == 1.0 else f" - {lit(c)}*{nm}"
    z = [affine(F[i], fs) for i in range(n)] if delay_steps else fs[:n]
    ln = [
        "def step(self, y_ref, dy_ref, y_s, h):",
        f"    if h != {lit(h)}:",
        "        return self._step_new_h(y_ref, dy_ref, y_s, h)",
        f"    {', '.join(xs)}{',' if N == 1 else ''} = self.xi",
        "    y = self.sensor_gain * y_s",
        f"    innov = {innov}",
    ]
    ln += [f"    f{i} = x{i} + {lit(M[i])}*innov" for i in range(N)]
    zn = [f"z{i}" for i in range(n)]
    ln += [f"    {zi} = {zx}" for zi, zx in zip(zn, z, strict=True)]
    ln += [
        f"    self.z = z = [{', '.join(zn)}]",
        f"    V = self._law(z, {'y_ref + dy_ref * h' if delay_steps else 'y_ref'}, dy_ref) - f{n}",
        f"    if not {lit(-S_BOUND)} <= V <= {lit(S_BOUND)}:",
        "        raise ArithmeticError(f'GFNTSMC divergence guard: V_c (scaled) = {V!r}')",
    ]
    Phi, Gam, Cbar, Dbar = filt
    Dbar = float(Dbar)
    dv = None if Dbar == 0.0 else ("V" if Dbar == 1.0 else f"{lit(Dbar)}*V")
    if Phi is not None:
        m = len(Gam)
        ws = [f"w{i}" for i in range(m)]
        rows = []
        for i in range(m):
            g = float(Gam[i])
            rows.append(affine(Phi[i], ws, None if g == 0.0 else ("V" if g == 1.0 else f"{lit(g)}*V")))
        ln += [
            f"    {', '.join(ws)}{',' if m == 1 else ''} = self.xf",
            f"    H = {affine(Cbar, ws, dv)}",
            f"    self.xf = [{', '.join(rows)}]",
        ]
    else:
        ln.append(f"    H = {dv or '0.0'}")
    ln += [
        f"    if not abs(H) <= {lit(H_BOUND)}:",
        f"        raise ArithmeticError(f'divergence guard: H* = {{H!r}} um exceeds {H_BOUND:g} um')",
        "    if self.feedforward:",
        "        u, u_app, H_app = self.ibw.command_apply(H)",
        "    else:",
        "        ibw = self.ibw",
        "        u = H / ibw.d",
        "        u_app = min(max(u, -self.u_max), self.u_max)",
        "        H_app = ibw.d * u_app",
    ]
    if Phi is None:
        ln.append(f"    V_app = H_app * {lit(btil0)}")
    else:
        ln.append("    V_app = V")
    rows = []
    for i in range(N):
        g = float(G[i])
        if delay_steps and i < n and g == 0.0:
            rows.append(f"z{i}")  # the prediction F xf the law used (the same sum)
            continue
        rows.append(affine(F[i], fs, None if g == 0.0 else ("V_app" if g == 1.0 else f"{lit(g)}*V_app")))
    ln += [
        f"    self.xi = [{', '.join(rows)}]",
        "    if not isfinite(u):",
        "        raise ArithmeticError(f'divergence guard: u = {u!r} V')",
        "    self.u = u",
        "    return u",
        "",
    ]
    return compile_function("\n".join(ln), "step", {"isfinite": math.isfinite})


class SmcBase:
    """Shared machinery; subclasses set ``self.T`` and implement ``_law``."""

    step_rtol = STEP_RTOL  # a step this close to a kept one is that step (nanopos.control.stepsize)

    def _setup(self, p: dict) -> None:
        self.design_modes = integer("design_modes", p["design_modes"])
        self.design_delay = integer("design_delay", p["design_delay"])
        self.delay_steps = integer("delay_steps", p["delay_steps"])
        self.e_scale = num("e_scale", p["e_scale"], 0.0)
        self.kf = (num("kf_qv", p["kf_qv"], 0.0), num("kf_qw", p["kf_qw"], 0.0), num("kf_r", p["kf_r"], 0.0))
        self.sensor_gain = num("sensor_gain", p["sensor_gain"], 0.0)
        self.u_max = num("u_max", p["u_max"], 0.0)
        self.feedforward = bool(p["feedforward"])
        self.h_design = num("h", p.get("h", 5e-5), 0.0)
        self.h_min = MIN_SAMPLE_FRACTION * self.h_design  # shorter steps are no sample (stepsize.py)
        bw = BoucWenParams(*(num(k, p[k]) for k in ("d", "a1", "a2", "a3")))
        self.model = DesignModel(self.design_modes, self.design_delay, self.T)
        self.n = self.model.n
        self.ibw = InverseBoucWen(bw, u_max=self.u_max)
        self._use_step(self.h_design)
        self.reset()

    def _build(self, h: float) -> None:
        self.h = h
        self.obs = PhaseObserver(self.model, h, self.delay_steps, *self.kf)
        self.filt = InverseFilter(self.model.btil, h / self.T)
        # the hot path runs on Python lists: for these sizes (N <= 12) plain loops beat numpy calls
        self._F = self.obs.F.tolist()
        self._G = self.obs.G.tolist()
        self._C = self.obs.C.tolist()
        self._M = self.obs.M.tolist()
        self._Fz = self._F[: self.n]  # rows giving the predicted phase variables
        f = self.filt
        self._fPhi, self._fGam = f.Phi.tolist(), f.Gam.tolist()
        self._fC, self._fD = (f.Cbar.tolist() if f.m else []), float(f.Dbar)
        self._a = self.model.a.tolist()
        # straight-line kernels of the same arithmetic (the per-step hot path)
        self._pre, self._post = observer_kernels(self._F, self._G, self._C, self._M, self.n, self.delay_steps)
        self._filt = filter_kernel(self._fPhi, self._fGam, self._fC, self._fD) if f.m else None
        self._btil0 = float(self.model.btil[0])
        # the whole step for this h in one generated function (instance attribute; the class
        # method ``SmcBase.step`` is the same computation on the kernels above)
        ff = (self._fPhi, self._fGam, self._fC, self._fD) if f.m else (None, None, None, self._fD)
        self.step = step_kernel(
            self._F, self._G, self._C, self._M, self.n, self.delay_steps, h, ff, self._btil0
        ).__get__(self)

    #: what ``_build`` sets: one discretisation (kept per step size by ``_use_step``)
    _BUILT = (
        "h",
        "obs",
        "filt",
        "_F",
        "_G",
        "_C",
        "_M",
        "_Fz",
        "_fPhi",
        "_fGam",
        "_fC",
        "_fD",
        "_a",
        "_pre",
        "_post",
        "_filt",
        "_btil0",
        "step",
    )

    def _use_step(self, h: float) -> float:
        """Make the discretisation of ``h`` current and return its step size: a kept one
        within ``STEP_RTOL`` of ``h`` (nanopos.control.stepsize), else one built for ``h``
        and kept (at most ``MAX_STEPS``; the design step is never dropped)."""
        builds = self.__dict__.setdefault("_builds", {})
        for key, b in builds.items():
            if abs(h - key) <= STEP_RTOL * key:
                self.__dict__.update(b)
                return key
        self._build(h)
        if len(builds) >= MAX_STEPS:
            del builds[next(k for k in builds if k != self.h_design)]
        builds[h] = {k: self.__dict__[k] for k in self._BUILT if k in self.__dict__}
        return h

    # generated functions cannot be pickled: leave them out and regenerate them on unpickling
    _GENERATED = ("_pre", "_post", "_filt", "step", "_law", "_builds")

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._GENERATED}

    def __setstate__(self, st: dict) -> None:
        self.__dict__.update(st)
        h = self.h
        self._use_step(self.h_design)
        self._use_step(h)
        if "_law_kernel" in dir(type(self)):
            self._law = self._law_kernel().__get__(self)

    # ---- interface ------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the state after construction: observer, filter and model copy at rest."""
        self.xi = [0.0] * self.obs.N
        self.xf = [0.0] * self.filt.m
        self.z = [0.0] * self.n
        self.ibw.reset()
        self.s = [0.0] * 9
        self.ds_last = 0.0
        self.u = 0.0

    def diagnostics(self) -> dict:
        """The last step's sliding variables ``s1..s9`` (0 beyond n - 1) and ``ds_last``."""
        d = {f"s{j}": self.s[j - 1] for j in range(1, 10)}
        d["ds_last"] = self.ds_last
        return d

    def get_state(self) -> dict:
        """The internal state as a JSON-able dict (what an FMU state stores)."""
        return {
            "xi": list(self.xi),
            "xf": list(self.xf),
            "bw": self.ibw.get_state(),
            "s": list(self.s),
            "ds_last": self.ds_last,
            "u": self.u,
            "h": self.h,
        }

    def step_state(self) -> tuple:
        """What a step changes of :meth:`get_state`, read after every step of the FMU (the
        state a refused step restores, :meth:`set_step_state`): one flat tuple of numbers
        (its sum checks their finiteness), the step size, the scalars, the lengths of the
        observer and filter states, then those states and the sliding variables."""
        bw = self.ibw.bw
        xi, xf = self.xi, self.xf
        return (self.h, self.ds_last, self.u, bw.u, bw.h, len(xi), len(xf), *xi, *xf, *self.s)

    def _step_state_len(self, st: tuple) -> int:
        """How many leading entries of ``st`` :meth:`SmcBase.step_state` wrote."""
        return 7 + st[5] + st[6] + len(self.s)

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        if st[0] != self.h:
            self._use_step(st[0])
        bw = self.ibw.bw
        self.ds_last, self.u, bw.u, bw.h = st[1:5]
        i = 7 + st[5]
        j = i + st[6]
        self.xi, self.xf, self.s = list(st[7:i]), list(st[i:j]), list(st[j : j + len(self.s)])

    def set_state(self, st: dict) -> None:
        """Restore the internal state ``st`` read by :meth:`get_state`."""
        if st["h"] != self.h:
            self._use_step(st["h"])
        self.xi = [float(v) for v in st["xi"]]
        self.xf = [float(v) for v in st["xf"]]
        self.ibw.set_state(st["bw"])
        self.s = list(st["s"])
        self.ds_last = st["ds_last"]
        self.u = st["u"]

    def _step_new_h(self, y_ref: float, dy_ref: float, y_s: float, h: float) -> float:
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"step size h = {h!r} s must be finite and > 0")
        if abs(h - self.h) > STEP_RTOL * self.h:
            # another rate: the observer and the filter are designed for one step size
            # (kept per step size, so hosts that alternate between rates build each once)
            self._use_step(h)
        # a step within STEP_RTOL of the current one is that step (rounding of the
        # host's time arithmetic): the constant-step arithmetic, bit for bit
        return self.step(y_ref, dy_ref, y_s, self.h)

    def step(self, y_ref: float, dy_ref: float, y_s: float, h: float) -> float:
        """One sampled-data step (module docstring): the command ``u`` [V] held over
        ``[t_k, t_k + h]`` from the samples at ``t_k`` of ``y_ref`` [um], ``dy_ref``
        [um/s] and ``y_s`` [V], ``h`` the step [s].  Instances run the generated
        ``step_kernel`` of their step size, the same computation as this method."""
        if h != self.h:
            if not (math.isfinite(h) and h > 0.0):
                raise ValueError(f"step size h = {h!r} s must be finite and > 0")
            h = self._use_step(h)  # within STEP_RTOL of a kept step: that step (_step_new_h)
        # Kalman measurement update and the phase variables the law acts on (observer_kernels)
        xf_, z = self._pre(self.xi, self.sensor_gain * y_s)
        self.z = z  # phase variables the law used (scaled time): for tests and diagnostics
        # the law, minus the disturbance estimate w^ = xf_[n]
        V = self._law(z, y_ref + dy_ref * h if self.delay_steps else y_ref, dy_ref) - xf_[self.n]
        if not -S_BOUND <= V <= S_BOUND:  # false for inf and nan too
            raise ArithmeticError(f"GFNTSMC divergence guard: V_c (scaled) = {V!r}")
        filt = self._filt
        if filt is not None:
            H, self.xf = filt(self.xf, V)
        else:
            H = self._fD * V
        if not abs(H) <= H_BOUND:
            raise ArithmeticError(f"divergence guard: H* = {H!r} um exceeds {H_BOUND:g} um")
        if self.feedforward:
            u, u_app, H_app = self.ibw.command_apply(H)
        else:
            ibw = self.ibw
            u = H / ibw.d
            u_app = min(max(u, -self.u_max), self.u_max)
            H_app = ibw.d * u_app
        if filt is None:
            V_app = H_app * self._btil0  # exact: what the linear part really gets (clamp)
        else:
            V_app = V  # the filter's output is not invertible step by step; clamp ignored
        self.xi = self._post(xf_, V_app)
        if not math.isfinite(u):
            raise ArithmeticError(f"divergence guard: u = {u!r} V")
        self.u = u
        return u

    # ---- linear model for the analysis module ---------------------------------------
    def _state_vec(self) -> np.ndarray:
        return np.array(list(self.xi) + list(self.xf), float)

    def _set_state_vec(self, v) -> None:
        N = self.obs.N
        self.xi = [float(x) for x in v[:N]]
        self.xf = [float(x) for x in v[N:]]

    def _linear_copy(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def linear_feedback_ss(self, h: float):
        """Discrete LTI model of the linear version at the step ``h`` (reference 0,
        feedforward off): ``x+ = A x + B y_s``, ``u = C x + D y_s`` (y_s [V], u [V]).

        Obtained by probing ``step`` of a linearised copy (alpha = 0, power terms
        off or linearised) with small basis states: the linear version is exactly
        linear as long as nothing clamps, and probes of 1e-6 never clamp.
        """
        lin = self._linear_copy()
        lin._build(h)
        lin.reset()
        N = len(lin._state_vec())
        amp = 1e-6
        A = np.zeros((N, N))
        C = np.zeros((1, N))
        for i in range(N):
            v = np.zeros(N)
            v[i] = amp
            lin._set_state_vec(v)
            lin.ibw.reset()
            u = lin.step(0.0, 0.0, 0.0, h)
            A[:, i] = lin._state_vec() / amp
            C[0, i] = u / amp
        lin._set_state_vec(np.zeros(N))
        lin.ibw.reset()
        u = lin.step(0.0, 0.0, amp, h)
        B = (lin._state_vec() / amp)[:, None]
        D = np.array([[u / amp]])
        return A, B, C, D


#: (description, unit, kind) of the parameters both sliding-mode FMUs declare
COMMON_SPECS = {
    "design_modes": (
        "modes of the nominal plant in the design model (1..4, from 716 Hz up)",
        None,
        "integer",
    ),
    "design_delay": (
        "delay in the design model: 0 none, 1 first-order lag, 2 the 2/2 Pade factor "
        "(n = 2*design_modes + 0/1/2)",
        None,
        "integer",
    ),
    "delay_steps": (
        "1: observer models one sample of input delay and the law acts on its one-step "
        "prediction; 0: no prediction",
        None,
        "integer",
    ),
    "beta": ("manifold coefficient of ds/dt (also the law's time unit)", "s", "real"),
    "phi1": ("linear reaching-law gain", "1/s", "real"),
    "e_scale": ("unit of the error in the law: e = (y - y_d)/e_scale", "um", "real"),
    "kf_qv": ("Kalman: std of the input noise per step (scaled V_c = beta^n V_c, in um)", "um", "real"),
    "kf_qw": ("Kalman: std of the input-disturbance random-walk step (scaled, in um)", "um", "real"),
    "kf_r": ("Kalman: measurement noise std", "um", "real"),
    "feedforward": ("inverse Bouc-Wen: u solves d*u - h(u) = H* (false: u = H*/d)", None, "boolean"),
    "sensor_gain": ("sensor sensitivity (y = sensor_gain * y_s)", "um/V", "real"),
    "d": ("nominal Bouc-Wen d of the controller's hysteresis model", "um/V", "real"),
    "a1": ("nominal Bouc-Wen alpha_1 of the controller's model", "um/V", "real"),
    "a2": ("nominal Bouc-Wen alpha_2 of the controller's model", "1/V", "real"),
    "a3": ("nominal Bouc-Wen alpha_3 of the controller's model", "1/V", "real"),
    "u_max": ("amplifier clamp followed by the controller's model copy", "V", "real"),
}
