"""runtime.geometry: inside flags and cut links of a closed mesh on the lattice."""

import time

import numpy as np
import pytest

from runtime.geometry import PERTURBATION, cut_links, inside_flags, mesh_lattice_geometry
from transport_lbm.meshes import octasphere


def _other_end(cuts):
    return cuts.node + cuts.sign[:, None].astype(int) * np.eye(3, dtype=int)[cuts.axis]


def _mesh_volume(p, t):
    return np.einsum("ij,ij->i", p[t[:, 0]], np.cross(p[t[:, 1]], p[t[:, 2]])).sum() / 6.0


@pytest.mark.parametrize("radius", [4.0, 8.0, 16.0])
def test_flag_volume_matches_mesh_volume(radius):
    """The node count approximates the enclosed volume with a surface-noise error O(a^2 / a^3)."""
    n = int(2 * radius + 6)
    centre = np.array([n / 2 - 0.37, n / 2 + 0.21, n / 2 + 0.05])
    p, t = octasphere(5, radius, centre)
    flags = inside_flags(p, t, (n, n, n))
    v_mesh = _mesh_volume(p - centre, t)
    assert abs(flags.sum() / v_mesh - 1) < 1.5 / radius**1.5


def test_sphere_volume_converges():
    """Relative error of the node count against 4/3 pi a^3 (fine mesh) falls with a."""
    errs = []
    for a in (4.0, 8.0, 16.0, 24.0):
        n = int(2 * a + 6)
        p, t = octasphere(6, a, (n / 2 + 0.13, n / 2 - 0.29, n / 2 + 0.41))
        errs.append(abs(inside_flags(p, t, (n, n, n)).sum() / (4 / 3 * np.pi * a**3) - 1))
    assert errs[-1] < 3e-3
    assert errs[-1] < errs[0] / 4


@pytest.mark.parametrize("centre", [(12.0, 12.0, 12.0), (12.3, 11.7, 12.55)])
def test_cut_links_cross_the_surface(centre):
    """Every cut link joins an inside and an outside node, every flag change along an axis is a
    reported cut, the crossing lies on the sphere, and each cut is reported from both ends."""
    n = 25
    p, t = octasphere(4, 8.0, centre)
    flags, cuts = mesh_lattice_geometry(p, t, (n, n, n))
    other = _other_end(cuts)
    a = flags[tuple(cuts.node.T)]
    b = flags[tuple(other.T)]
    assert np.all(a != b)
    np.testing.assert_array_equal(a, cuts.inside)
    for ax in range(3):
        changes = np.count_nonzero(np.diff(flags.astype(int), axis=ax))
        assert changes == np.sum((cuts.axis == ax) & (cuts.sign > 0))
        assert changes == np.sum((cuts.axis == ax) & (cuts.sign < 0))
    assert np.all((cuts.b > 0) & (cuts.b < 1))
    x = cuts.node + cuts.b[:, None] * (other - cuts.node)
    r = np.linalg.norm(x - np.array(centre), axis=1)
    assert np.all(np.abs(r - 8.0) < 0.05)
    # outward normal points away from the centre; the inside end sees it ahead when inside
    assert np.all(np.einsum("ij,ij->i", cuts.normal, x - np.array(centre)) > 0.95 * 8.0)
    d = np.where(cuts.inside, 1, -1) * cuts.sign * cuts.normal[np.arange(len(cuts)), cuts.axis]
    assert np.all(d > 0)


def test_translation_gives_translated_result():
    n = 30
    p, t = octasphere(4, 7.0, (11.3, 12.6, 10.45))
    shift = np.array([5, -2, 7])
    f1, c1 = mesh_lattice_geometry(p, t, (n, n, n))
    f2, c2 = mesh_lattice_geometry(p + shift, t, (n, n, n))
    np.testing.assert_array_equal(np.roll(f1, shift, axis=(0, 1, 2)), f2)
    k1 = np.lexsort((c1.direction, *(c1.node + shift).T))
    k2 = np.lexsort((c2.direction, *c2.node.T))
    np.testing.assert_array_equal((c1.node + shift)[k1], c2.node[k2])
    np.testing.assert_allclose(c1.b[k1], c2.b[k2], atol=1e-9)
    np.testing.assert_array_equal(c1.triangle[k1], c2.triangle[k2])


def test_degenerate_sphere_on_nodes():
    """A sphere centred on a node with mesh vertices exactly on lattice lines and nodes."""
    n = 21
    p, t = octasphere(3, 6.0, (10.0, 10.0, 10.0))
    flags, cuts = mesh_lattice_geometry(p, t, (n, n, n))
    assert np.all(flags[tuple(cuts.node.T)] != flags[tuple(_other_end(cuts).T)])
    assert flags[10, 10, 10] and not flags[0, 0, 0]
    assert len(cut_links(p, t, (n, n, n))) == len(cuts)
    assert np.all(np.abs(PERTURBATION) < 1e-6)


def test_fast_for_a_reference_membrane():
    """4098-node membrane of radius 16 on a 200x80x80 lattice: well under 0.1 s (warm)."""
    p, t = octasphere(5, 16.0, (100.2, 40.1, 39.8))
    mesh_lattice_geometry(p, t, (200, 80, 80))
    t0 = time.perf_counter()
    flags, cuts = mesh_lattice_geometry(p, t, (200, 80, 80))
    assert time.perf_counter() - t0 < 0.1
    assert abs(flags.sum() / (4 / 3 * np.pi * 16**3) - 1) < 0.02
