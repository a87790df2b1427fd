"""Analytic solutions used by the validation tests and the benchmark."""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

__all__ = ["gaussian_pulse", "sphere_roots", "sphere_uptake"]


def gaussian_pulse(shape, centre, velocity, diffusivity, t0, t, amplitude=1.0):
    """Advected, diffusing Gaussian pulse in a periodic box (sum over the nearest images).

    ``c(x, t) = A (t0 / (t0 + t))^{3/2} exp(-|x - x0 - u t|^2 / (4 D (t0 + t)))``, the solution of
    ``dc/dt + u . grad c = D lap c`` with initial width ``sqrt(2 D t0)``.

    Parameters
    ----------
    shape : tuple of int
    centre, velocity : sequence of 3 float
    diffusivity, t0, t, amplitude : float

    Returns
    -------
    ndarray, shape ``shape``
    """
    T = t0 + t
    out = np.ones(shape)
    for a in range(3):
        n = shape[a]
        x = np.arange(n, dtype=float)
        xc = centre[a] + velocity[a] * t
        d = (x - xc + 0.5 * n) % n - 0.5 * n
        prof = sum(np.exp(-((d + m * n) ** 2) / (4 * diffusivity * T)) for m in (-1, 0, 1))
        sh = [1, 1, 1]
        sh[a] = n
        out = out * prof.reshape(sh)
    return amplitude * (t0 / T) ** 1.5 * out


def sphere_roots(L: float, n: int = 40) -> np.ndarray:
    """First ``n`` positive roots of ``1 - z cot z = L`` (Crank, *The Mathematics of Diffusion*,
    sec. 6.3; root ``k`` lies in ``((k - 1) pi, k pi)``; for L = 1 it is ``(k - 1/2) pi``)."""
    f = lambda z: 1.0 - z / np.tan(z) - L  # noqa: E731
    eps = 1e-12
    return np.array([brentq(f, (k - 1) * np.pi + eps if k > 1 else eps, k * np.pi - eps)
                     for k in range(1, n + 1)])


def sphere_uptake(t, radius: float, diffusivity: float, permeability: float, n: int = 60):
    """Volume-averaged concentration inside a sphere held at ``c_inf = 1`` outside, empty at t = 0.

    ``c-bar/c_inf = 1 - sum_n 6 L^2 exp(-z_n^2 D t / a^2) / (z_n^2 (z_n^2 + L (L - 1)))``,
    ``L = P a / D`` (tests/data/README.md; Crank sec. 6.3).

    Parameters
    ----------
    t : array_like
        Times (lattice steps).
    radius, diffusivity, permeability : float

    Returns
    -------
    ndarray
    """
    L = permeability * radius / diffusivity
    z = sphere_roots(L, n)
    t = np.asarray(t, dtype=float)
    terms = 6 * L**2 / (z**2 * (z**2 + L * (L - 1)))
    return 1.0 - np.sum(terms * np.exp(-np.multiply.outer(t, z**2) * diffusivity / radius**2), axis=-1)
