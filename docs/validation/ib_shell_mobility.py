"""Mobility of a fixed spherical shell of immersed-boundary markers, against the TRT Lambda.

    .venv/bin/python docs/validation/ib_shell_mobility.py --radius 4 8 --magic 0.1875 0.375 1.899
    .venv/bin/python docs/validation/ib_shell_mobility.py --radius 4 --box 4 6 8 --magic 0.375

A sphere of radius a (octahedron mesh, edge about half a lattice spacing) is held fixed in a
periodic box of ``box * a`` nodes (TRT, tau = 1, peskin4) and carries one of three l = 2 force
patterns per area (Y = x z / a^2 on the unit sphere, n the normal):

* R (radial):     f = Y n
* P (poloidal):   f = a grad_s Y       (tangential)
* T (toroidal):   f = n x a grad_s Y   (tangential)

The steady interpolated marker velocity, projected on the same pattern (area-weighted), gives the
mobility in units of a / mu. Exact values for a sharp sheet in unbounded Stokes flow (single-layer
potential on a sphere, equal viscosities): T -> T = 1/(2l + 1) = 1/5; R -> R = 2 l (l + 1) /
((2l - 1)(2l + 1)(2l + 3)) = 4/35 = 0.1143 (the l = 2 relaxation rate of a drop with lambda = 1,
(mu a / sigma) (19 lambda + 16)(2 lambda + 3) / (40 (lambda + 1)) = 2.1875, with the normal force
sigma (l - 1)(l + 2)/a per unit deformation). The periodic box adds a few percent (measured by
``--box``). Writes ``ib_shell_mobility.json`` next to this file (appends).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
EXACT = {"R": 4.0 / 35.0, "T": 0.2}


def node_areas(x, t):
    """One third of the adjacent triangles' areas per node."""
    ar = 0.5 * np.linalg.norm(np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]), axis=1)
    a = np.zeros(len(x))
    np.add.at(a, t.ravel(), np.repeat(ar / 3.0, 3))
    return a


def patterns(x, c):
    """The three l = 2 patterns at the markers."""
    n = (x - c) / np.linalg.norm(x - c, axis=1)[:, None]
    y = n[:, 0] * n[:, 2]
    grad = np.stack([n[:, 2], np.zeros(len(n)), n[:, 0]], 1)
    grad -= (grad * n).sum(1)[:, None] * n
    return {"R": y[:, None] * n, "P": grad, "T": np.cross(n, grad)}


def mobility(radius, magic, box=4.0, tau=1.0, kernel="peskin4", region_margin=None,
             names=("R", "P", "T")):
    """``{pattern: {pattern: coefficient}}`` of the steady interpolated velocity, for the force
    patterns ``names``.

    ``region_margin``: the cross-slot's configuration instead of one Lambda everywhere: ``magic``
    on the lattice and ``sheet_magic(kernel)`` on the shell's box grown by this many nodes
    (:meth:`flow_lbm.solver.FlowSolver.set_force_magic_box`).
    """
    from flow_lbm.ib import Support, sheet_magic
    from flow_lbm.solver import FlowSolver
    from membrane_fem.mesh import octahedron_sphere

    n = int(round(box * radius))
    c = np.array([n / 2 - 0.37, n / 2 - 0.21, n / 2 - 0.13])  # off the lattice symmetry
    x, t = octahedron_sphere(max(2, int(round(4 + np.log2(radius / 4.0)))), radius, c)
    area = node_areas(x, t)
    pats = patterns(x, c)
    nu = (tau - 0.5) / 3.0
    sup = Support(kernel)
    sup.update(x, (n, n, n), "shell")
    chunk = int(0.25 * n * n / nu / (4 * np.pi ** 2)) + 50  # a quarter of the slowest decay
    region = {} if region_margin is None else {"force_magic": sheet_magic(kernel)}
    sbox = tuple((int(np.floor(x[:, a].min())) - 2, int(np.floor(x[:, a].max())) + 3)
                 for a in range(3))
    out = {}
    for name in names:
        g = pats[name]
        s = FlowSolver((n, n, n), tau, collision="trt", magic=magic, force_field=True, **region)
        if region_margin is not None:
            s.set_force_magic_box(sbox, region_margin)
        sup.spread(1e-5 * g * area[:, None], s.force)
        u, old = np.zeros_like(x), None
        for _ in range(400):
            s.step(chunk)
            sup.interpolate(s.velocity(), out=u)
            if old is not None and np.abs(u - old).max() < 1e-6 * np.abs(u).max():
                break
            old = u.copy()
        scale = 1e-5 * radius / nu
        out[name] = {m: float((area[:, None] * u * h).sum() / (area[:, None] * h * h).sum()) / scale
                     for m, h in pats.items()}
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--radius", type=float, nargs="+", default=[4.0, 8.0])
    p.add_argument("--magic", type=float, nargs="+", default=[0.1875, 0.375, 1.899])
    p.add_argument("--box", type=float, nargs="+", default=[4.0])
    args = p.parse_args()
    for a in args.radius:
        for box in args.box:
            for lam in args.magic:
                t0 = time.perf_counter()
                m = mobility(a, lam, box)
                row = {"radius": a, "box": box, "magic": lam, "wall_s": time.perf_counter() - t0,
                       "RR": m["R"]["R"], "PP": m["P"]["P"], "TT": m["T"]["T"],
                       "RP": m["R"]["P"], "PR": m["P"]["R"],
                       "RR_error": m["R"]["R"] / EXACT["R"] - 1,
                       "TT_error": m["T"]["T"] / EXACT["T"] - 1}
                print(json.dumps(row), flush=True)
                with open(HERE / "ib_shell_mobility.json", "a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
