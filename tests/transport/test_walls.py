"""Solid walls in the transport lattice (transport_lbm.walls): the geometry lists, exact
conservation and empty solids, bounce-back walls equal to zero-flux faces, inflow only through
the openings, and the stand-alone case's geometry and sphere checks."""

import numpy as np
import pytest

from runtime.errors import CaseError
from transport_lbm.solver import TransportSolver
from transport_lbm.walls import crossslot_solid, duct_solid, wall_geometry

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
ZERO_FLUX = {f: "zero_flux" for f in FACES}


def _runs_mask(w, shape):
    m = np.zeros(shape, dtype=bool)
    nx, ny, _ = shape
    for r in range(nx * ny):
        for q in range(w.run_ptr[r], w.run_ptr[r + 1]):
            m[r // ny, r % ny, w.run_lo[q] - 1:w.run_hi[q] - 1] = True
    return m


@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, True)])
def test_runs_and_links_match_the_solid_flags(periodic, rng):
    shape = (7, 6, 9)
    solid = rng.random(shape) < 0.3
    w = wall_geometry(shape, solid, periodic)
    assert np.array_equal(_runs_mask(w, shape), ~solid)
    want = set()
    c = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    for x in np.argwhere(~solid):
        for p, ci in enumerate(c, start=1):
            y = x + ci
            if any(not periodic[a] and not 0 <= y[a] < shape[a] for a in range(3)):
                continue
            y %= shape
            if solid[tuple(y)]:
                want.add((tuple(x + 1), tuple(y + 1), p))
    got = {(tuple(f), tuple(s), int(p)) for f, s, p in zip(w.fluid_node, w.solid_node,
                                                               w.direction)}
    assert got == want


def test_crossslot_box_is_the_flow_geometry():
    """The stand-alone cross-slot box (n, m) has the solid nodes of flow_lbm.crossslot with
    halfway walls (wall_offset 0.5)."""
    from flow_lbm.crossslot import crossslot

    for n, arm in ((6, 1.0), (8, 2.0)):
        cs = crossslot(n, arm, 0.02, 0.5)
        assert np.array_equal(crossslot_solid(n, cs.m), cs.solid)


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_closed_box_with_solids_conserves_and_keeps_solids_empty(collision, rng):
    """Random solid nodes (periodic x, zero-flux faces elsewhere), random velocity and
    concentration: the total solute is conserved to round-off over 300 steps and every solid
    node holds exactly 0 after every step (solute_in_solid_max == 0.0)."""
    shape = (12, 9, 10)
    solid = rng.random(shape) < 0.25
    bd = dict(ZERO_FLUX, **{"x-": "periodic", "x+": "periodic"})
    s = TransportSolver(shape, 0.03, collision=collision, boundaries=bd, solid=solid)
    s.set_velocity(0.03 * rng.standard_normal((3,) + shape))
    s.set_concentration(rng.random(shape))
    assert s.solute_in_solid_max() == 0.0
    m0 = s.total_solute()
    worst = 0.0
    for _ in range(30):
        s.step(10)
        worst = max(worst, s.solute_in_solid_max())
    assert worst == 0.0
    assert abs(s.total_solute() / m0 - 1) < 1e-13
    assert np.all(s.concentration()[solid] == 0.0)


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_solid_duct_walls_equal_zero_flux_faces(collision, rng):
    """A duct whose walls are solid node layers is bitwise the same computation as the same
    duct with zero-flux faces: the halfway bounce-back at a wall link is the zero-flux face
    rule, and the hybrid scheme drops its differences at the same nodes."""
    inner = (10, 6, 7)
    u = 0.04 * rng.standard_normal((3,) + inner)
    c0 = rng.random(inner)
    faces = dict(ZERO_FLUX, **{"x-": "periodic", "x+": "periodic"})
    a = TransportSolver(inner, 0.04, collision=collision, boundaries=faces)
    a.set_velocity(u)
    a.set_concentration(c0)
    outer = (10, 8, 9)
    b = TransportSolver(outer, 0.04, collision=collision, boundaries=faces,
                        solid=duct_solid(outer, 1))
    ub = np.zeros((3,) + outer)
    ub[:, :, 1:-1, 1:-1] = u
    cb = np.zeros(outer)
    cb[:, 1:-1, 1:-1] = c0
    b.set_velocity(ub)
    b.set_concentration(cb)
    a.step(60)
    b.step(60)
    np.testing.assert_array_equal(b.concentration()[:, 1:-1, 1:-1], a.concentration())
    assert b.solute_in_solid_max() == 0.0


def test_inflow_enters_only_through_the_openings():
    """Cross-slot box, empty, at rest, inflow c_w = 1 on the x faces: at the first step the
    anti-bounce-back brings 2 w c_w = 1/4 into each fluid node of the two inlet openings
    (2 n^2 nodes), nothing through their solid part (the whole faces have n (n + 2m) nodes)."""
    n, m = 6, 4
    solid = crossslot_solid(n, m)
    shape = solid.shape
    bd = {"x-": ("inflow", 1.0), "x+": ("inflow", 1.0), "y-": "zero_flux", "y+": "zero_flux",
          "z-": "outflow", "z+": "outflow"}
    s = TransportSolver(shape, 0.05, boundaries=bd, solid=solid)
    s.set_concentration(0.0)
    s.step(1)
    assert s.total_solute() == pytest.approx(0.25 * 2 * n * n, rel=1e-14)
    s.step(400)
    c = s.concentration()
    assert s.solute_in_solid_max() == 0.0
    assert c[~solid].min() > 0.0 and np.all(c[solid] == 0.0)


def test_solid_refusals():
    with pytest.raises(CaseError, match="geometry.solid: expected shape"):
        TransportSolver((4, 4, 4), 0.1, solid=np.zeros((4, 4, 5), bool) | True)
    with pytest.raises(CaseError, match="geometry.solid: every node is solid"):
        TransportSolver((4, 4, 4), 0.1, solid=np.ones((4, 4, 4), bool))
    from transport_lbm.walls import check_wall_offset

    check_wall_offset(0.5)
    with pytest.raises(CaseError, match=r"^flow.wall_offset: the transport's walls are halfway"):
        check_wall_offset(0.4)


STANDALONE = """
[lattice]
shape = {shape}

[transport]
diffusivity = 0.05

[transport.boundaries]
x_lo = {{ kind = "inflow", value = 1.0 }}
x_hi = {{ kind = "inflow", value = 1.0 }}
y_lo = {{ kind = "zero_flux" }}
y_hi = {{ kind = "zero_flux" }}
z_lo = {{ kind = "outflow" }}
z_hi = {{ kind = "outflow" }}

[geometry]
kind = "crossslot"
resolution = 6
arm_nodes = 4

[run]
steps = 30
diagnostics_every = 10
"""


def test_standalone_crossslot_geometry(tmp_path, capsys):
    import json

    from transport_lbm.__main__ import main

    case = tmp_path / "case.toml"
    case.write_text(STANDALONE.format(shape=[14, 6, 14]))
    assert main([str(case), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["solute_in_solid_max"] == 0.0 and summary["total_solute"] > 0
    capsys.readouterr()
    case.write_text(STANDALONE.format(shape=[14, 6, 16]))
    assert main([str(case), "--out", str(tmp_path / "run2"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: geometry.resolution: ")


SPHERE = """
[lattice]
shape = [20, 18, 16]

[transport]
diffusivity = 0.05

[membrane]
kind = "sphere"
radius = {radius}
{centre}

[run]
steps = 2
"""


@pytest.mark.parametrize("radius,centre", [(8.0, ""), (4.0, "centre = [2.0, 9.0, 8.0]"),
                                           (30.0, "centre = [10.0, 9.0, 8.0]")])
def test_standalone_refuses_a_sphere_outside_its_box(tmp_path, capsys, radius, centre):
    from transport_lbm.__main__ import main

    case = tmp_path / "case.toml"
    case.write_text(SPHERE.format(radius=radius, centre=centre))
    out = tmp_path / "run"
    assert main([str(case), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: membrane.radius: a sphere of radius")
    assert not out.exists()


def test_solid_check_full_and_at_the_wall():
    """The cheap check looks at the solid nodes next to the fluid (the only ones a step
    writes), the full one at every solid node."""
    solid = crossslot_solid(4, 4)
    s = TransportSolver(solid.shape, 0.05, boundaries=ZERO_FLUX, solid=solid)
    s.set_concentration(1.0)
    s.step(3)
    assert s.solute_in_solid_max() == s.solute_in_solid_max(full=False) == 0.0
    s._src[2][1, 2, 1] = 0.5  # node (0, 1, 0): a corner block's deep inside
    assert s.solute_in_solid_max() == 0.5 and s.solute_in_solid_max(full=False) == 0.0
    s._src[2][1, 2, 1] = 0.0
    s._src[4][4, 2, 4] = -0.25  # node (3, 1, 3): next to the fluid node (4, 1, 3)
    assert s.solute_in_solid_max() == s.solute_in_solid_max(full=False) == 0.25


def test_standalone_refuses_a_sphere_that_moves_out_of_its_box(tmp_path, capsys):
    from transport_lbm.__main__ import main

    case = tmp_path / "case.toml"
    case.write_text(SPHERE.format(radius=4.0, centre="velocity = [0.0, 0.0, 0.5]")
                    .replace("steps = 2", "steps = 8"))
    assert main([str(case), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: membrane.velocity: the sphere moving at "
                                               "0.5 along z leaves the box within the 8 steps")
