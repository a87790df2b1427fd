"""The physics of the coupled cross-slot scene (issue 10 point 5), cheaply: the viscosity
contrast updated on the membrane's box only, the cached steady background flow of the spin-up,
the initial perturbation that selects the spiral branch, and the refusal of the lattices known
to blow up."""

import numpy as np
import pytest

from coupler.errors import CaseError
from coupler.geometry import inside_flags, inside_flags_box, mesh_box
from flow_lbm.participant import FlowParticipant
from membrane_fem.mesh import octahedron_sphere


def _contrast_participant(section, triangles):
    p = FlowParticipant(section)
    p.solver = p._build(1)
    p.triangles = triangles
    p.inside = None
    p.tau_field = None
    p.contrast_box = None
    return p


def _moving_membranes(center, steps):
    """A deforming, translating sphere (258 nodes): a fractional shift, a stretch along x and
    a shear each step, so the box grows, shrinks and moves; the last position jumps far (the
    previous and current boxes are disjoint) and the one before crosses the lattice's
    low-x face (the box is clipped)."""
    x0, tri = octahedron_sphere(3, 3.3, (0.0, 0.0, 0.0))
    out = []
    for n in range(steps):
        a = 1.0 + 0.07 * np.sin(0.9 * n)
        x = x0 * np.array([a, 1.0, 1.0 / a])
        x[:, 0] += 0.23 * np.sin(1.7 * n) * x[:, 2]
        out.append(x + np.asarray(center) + np.array([0.37 * n, 0.11 * n, -0.29 * n]))
    out.append(x0 + np.array([1.2, center[1], center[2]]))
    out.append(x0 + np.asarray(center) + np.array([14.6, 0.2, 11.3]))
    return out, tri


@pytest.mark.parametrize("scene", ["shear", "crossslot"])
def test_contrast_on_the_box_equals_the_full_computation(scene):
    """Inside flags and tau per node after each update equal, bitwise, the full-lattice
    computation (inside_flags over the lattice, tau_in inside, tau_out elsewhere) over a
    moving, deforming membrane: nodes that left the box go back to tau_out."""
    if scene == "shear":
        section = {"scene": "shear", "shape": [40, 14, 40], "shear_rate": 1e-3, "tau": 0.8,
                   "viscosity_ratio": 5.0}
    else:
        section = {"scene": "crossslot", "resolution": 12, "arm_length": 1.0, "u_mean": 0.02,
                   "tau": 0.7, "viscosity_ratio": 0.2}
    xs, tri = _moving_membranes((12.5, 6.3, 13.1), 8)
    p = _contrast_participant(section, tri)
    shape = p.shape
    tau_out = section["tau"]
    tau_in = 0.5 + section["viscosity_ratio"] * (tau_out - 0.5)
    seen = 0
    for x in xs:
        p._contrast(x)
        full = inside_flags(x, tri, shape)
        np.testing.assert_array_equal(p.inside, full)
        want = np.where(full, tau_in, tau_out).astype(p.solver.dtype)
        np.testing.assert_array_equal(p.solver.state_arrays()["tau_field"], want)
        seen += int(full.sum())
    assert seen > 8 * 100  # the membrane held nodes at every position


def test_inside_flags_box_touches_only_its_box():
    x, tri = octahedron_sphere(3, 4.0, (10.2, 9.7, 8.4))
    shape = (24, 20, 18)
    full = inside_flags(x, tri, shape)
    box = mesh_box(x, shape)
    assert box == ((6, 15), (5, 14), (4, 13))  # floor(c - r), floor(c + r) + 1
    flags = np.ones(shape, dtype=bool)
    inside_flags_box(x, tri, shape, flags, box)
    sl = tuple(slice(a, b) for a, b in box)
    np.testing.assert_array_equal(flags[sl], full[sl])
    flags[sl] = True
    assert flags.all()  # nothing outside the box written
    assert full.sum() == full[sl].sum() > 200  # every inside node lies in the box
    with pytest.raises(ValueError, match="box"):
        inside_flags_box(x, tri, shape, flags, ((0, 25), (0, 20), (0, 18)))
