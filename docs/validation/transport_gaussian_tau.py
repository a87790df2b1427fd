"""Accuracy near tau = 1/2: relative L2 error of a smooth Gaussian pulse (docs/validation/transport_gaussian.md).

Box 48 x 24 x 24, periodic, initial standard deviation 3 (``t0 = 9 / (2 D)``), u = (0.1, 0, 0),
200 steps, against :func:`transport_lbm.analytic.gaussian_pulse`; BGK and the hybrid collision at
beta = 0.95, 0.5, 0.3, for D = 1e-3, 1e-4, 1e-5 (tau - 1/2 = 4 D on D3Q7). A few seconds::

    .venv/bin/python docs/validation/transport_gaussian_tau.py
"""

import numpy as np

from transport_lbm.analytic import gaussian_pulse
from transport_lbm.solver import TransportSolver

SHAPE = (48, 24, 24)
VELOCITY = np.array([0.1, 0.0, 0.0])
SIGMA = 3.0
STEPS = 200
SCHEMES = (("bgk", 0.95), ("hybrid", 0.95), ("hybrid", 0.5), ("hybrid", 0.3))


def pulse_error(d: float, collision: str, beta: float) -> float:
    """Relative L2 error of the pulse after :data:`STEPS` steps."""
    centre = 0.5 * np.array(SHAPE, dtype=float)
    t0 = SIGMA ** 2 / (2.0 * d)
    s = TransportSolver(SHAPE, d, collision=collision, beta=beta)
    s.set_velocity(VELOCITY)
    s.set_concentration(gaussian_pulse(SHAPE, centre, VELOCITY, d, t0, 0.0), with_gradient=True)
    s.step(STEPS)
    ref = gaussian_pulse(SHAPE, centre, VELOCITY, d, t0, STEPS)
    return float(np.linalg.norm(s.concentration() - ref) / np.linalg.norm(ref))


def main() -> None:
    print("| D (tau - 1/2) | " + " | ".join(f"{c} beta {b}" for c, b in SCHEMES) + " |")
    for d in (1e-3, 1e-4, 1e-5):
        errs = [pulse_error(d, c, b) for c, b in SCHEMES]
        print(f"| {d:g} ({4 * d:g}) | " + " | ".join(f"{100 * e:.2f} %" for e in errs) + " |")


if __name__ == "__main__":
    main()
