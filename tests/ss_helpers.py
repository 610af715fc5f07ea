"""Helpers shared by the controller tests: discrete state-space responses."""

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
