"""Mesh builders, meshio input and the closed/oriented checks."""

import numpy as np
import pytest

from runtime.errors import CaseError
from membrane_fem.mesh import check_closed_oriented, edges_of, icosahedron_sphere, octahedron_sphere, read_mesh


@pytest.mark.parametrize("r", range(6))
def test_octahedron_counts(r):
    x, t = octahedron_sphere(r, radius=2.0, center=(1.0, 2.0, 3.0))
    assert t.shape == (8 * 4**r, 3) and x.shape == (4 * 4**r + 2, 3)
    assert x.dtype == np.float64 and t.dtype == np.int64
    np.testing.assert_allclose(np.linalg.norm(x - [1, 2, 3], axis=1), 2.0, rtol=1e-14)
    check_closed_oriented(x, t)
    assert len(x) - len(edges_of(t)) + len(t) == 2  # Euler characteristic of a sphere


@pytest.mark.parametrize("r", range(4))
def test_icosahedron_counts(r):
    x, t = icosahedron_sphere(r)
    assert t.shape == (20 * 4**r, 3) and x.shape == (10 * 4**r + 2, 3)
    check_closed_oriented(x, t)


def test_r5_is_reference_study_mesh():
    x, t = octahedron_sphere(5)
    assert (len(x), len(t)) == (4098, 8192)


def test_refuses_inward_orientation():
    x, t = octahedron_sphere(1)
    with pytest.raises(CaseError, match="clockwise"):
        check_closed_oriented(x, t[:, ::-1])


def test_refuses_inconsistent_orientation():
    x, t = octahedron_sphere(1)
    t = t.copy()
    t[3] = t[3, ::-1]
    with pytest.raises(CaseError, match="orientation"):
        check_closed_oriented(x, t)


def test_refuses_open_surface():
    x, t = octahedron_sphere(1)
    with pytest.raises(CaseError, match="open"):
        check_closed_oriented(x, t[1:])


def test_refuses_degenerate():
    x, t = octahedron_sphere(1)
    x = x.copy()
    x[t[0, 1]] = x[t[0, 0]]
    with pytest.raises(CaseError):
        check_closed_oriented(x, t)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # inside meshio's STL sniffing
def test_meshio_roundtrip_stl(tmp_path):
    import meshio

    x, t = icosahedron_sphere(2, radius=3.0)
    path = tmp_path / "cell.stl"
    meshio.write_points_cells(path, x[t].reshape(-1, 3), [("triangle", np.arange(3 * len(t)).reshape(-1, 3))])
    y, s = read_mesh(path, center=(5.0, 5.0, 5.0))
    assert y.shape == x.shape and s.shape == t.shape
    np.testing.assert_allclose(y.mean(axis=0), 5.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(y - 5.0, axis=1), 3.0, rtol=1e-6)


def test_read_mesh_missing_file(tmp_path):
    with pytest.raises(CaseError, match="no such file"):
        read_mesh(tmp_path / "nothing.stl")
