"""flow_lbm.prolong: coarse fields carried onto the lattice with twice the nodes."""

import numpy as np
import pytest

from flow_lbm.prolong import coarse_coordinates, prolong_fields


def test_node_positions_match_across_lattices():
    # node i of n across a halfway-walled channel of width W sits at (i + 1/2) W / n
    n_c, r = 6, 2
    x_f = (np.arange(r * n_c) + 0.5) / (r * n_c)
    x_c = (coarse_coordinates((r * n_c,), r)[0] + 0.5) / n_c
    np.testing.assert_allclose(x_c, x_f, atol=1e-15)


def test_linear_fields_are_reproduced_away_from_the_edges():
    rng = np.random.default_rng(7)
    shape_c = (6, 5, 7)
    g = np.indices(shape_c).astype(float)
    a = rng.standard_normal(4)
    rho_c = 1.0 + 1e-3 * (a[0] + a[1] * g[0] + a[2] * g[1] + a[3] * g[2])
    u_c = np.stack([0.01 * g[0], -0.02 * g[1], 0.005 * (g[0] + g[2])])
    rho_f, u_f = prolong_fields(rho_c, u_c, None, tuple(2 * n for n in shape_c))
    f = (np.indices(rho_f.shape) + 0.5) / 2 - 0.5
    inner = tuple(slice(1, -1) for _ in range(3))
    want_rho = 1.0 + 1e-3 * (a[0] + a[1] * f[0] + a[2] * f[1] + a[3] * f[2])
    np.testing.assert_allclose(rho_f[inner], want_rho[inner], atol=1e-14)
    np.testing.assert_allclose(u_f[0][inner], 0.01 * f[0][inner], atol=1e-14)
    np.testing.assert_allclose(u_f[2][inner], 0.005 * (f[0] + f[2])[inner], atol=1e-14)


def test_solid_nodes_are_no_slip_and_carry_no_density():
    shape_c = (4, 4, 4)
    solid = np.zeros(shape_c, bool)
    solid[:2] = True
    rho_c = np.where(solid, 123.0, 1.0)  # a solid node's density must not leak into the fluid
    u_c = np.where(solid, 0.0, 0.02)[None] * np.ones((3, 1, 1, 1))
    rho_f, u_f = prolong_fields(rho_c, u_c, solid, (8, 8, 8))
    np.testing.assert_allclose(rho_f, 1.0, atol=1e-14)
    # fine plane x_f = 3 lies at coarse 1.25: a quarter of the way from the solid to the fluid
    np.testing.assert_allclose(u_f[0, 3], 0.25 * 0.02, atol=1e-14)
    np.testing.assert_allclose(u_f[0, 5:], 0.02, atol=1e-14)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="not 2 x the coarse shape"):
        prolong_fields(np.ones((4, 4, 4)), np.zeros((3, 4, 4, 4)), None, (8, 8, 9))
