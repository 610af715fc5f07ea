"""Helpers shared by the controller tests: discrete state-space responses, state round trip."""

import json
import math

import numpy as np

H = 5e-5


def ss_run(A, B, C, D, ys):
    """Response of ``x+ = A x + B y, u = C x + D y`` to the samples ys."""
    x = np.zeros(A.shape[0])
    out = []
    for y in ys:
        out.append((C @ x)[0] + D[0, 0] * y)
        x = A @ x + B[:, 0] * y
    return np.array(out)


def ss_freq(A, B, C, D, f, h=H):
    """Frequency response of the discrete model at f [Hz] (step h)."""
    z = np.exp(1j * 2 * np.pi * f * h)
    return (C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D)[0, 0]


def assert_state_round_trip(c, seed: int, h: float = H) -> None:
    """100 steps, a JSON round trip of the state, then the same 100 steps twice
    from it: bit-identical commands (the state is complete and serialisable)."""
    rng = np.random.default_rng(seed)
    for k in range(100):
        c.step(5 * math.sin(k / 20), 0.0, rng.normal(0, 0.5), h)
    st = json.loads(json.dumps(c.get_state()))
    ins = [(5 * math.sin(k / 20), 0.0, rng.normal(0, 0.5)) for k in range(100, 200)]
    run1 = [c.step(*i, h) for i in ins]
    c.set_state(st)
    run2 = [c.step(*i, h) for i in ins]
    assert run1 == run2
