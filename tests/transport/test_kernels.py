"""The fused hybrid kernel against the two-pass reference (pull_density + fill_scalar_halo +
stream_collide_hybrid with c(t) = sum of the post-collision planes), and the cheap finiteness
probe."""

import numpy as np
import pytest

from transport_lbm import fields
from transport_lbm.boundaries import fill_scalar_halo
from transport_lbm.collision import (pull_density, stream_collide_hybrid,
                                     stream_collide_hybrid_fused)
from transport_lbm.storage import allocate_planes
from transport_lbm.walls import wall_geometry


@pytest.mark.parametrize("periodic", [(True, True, True), (False, True, False), (True, False, True)])
@pytest.mark.parametrize("nchunks", [1, 2, 3, 11])
def test_fused_hybrid_is_bitwise_equal_to_two_pass(periodic, nchunks, rng):
    shape = (11, 6, 5)
    nx, ny, nz = shape
    src = allocate_planes(shape, 7, np.float64)
    for p in src:
        p[...] = rng.random(p.shape)
    u = 0.05 * rng.standard_normal((3,) + shape)
    tau = 0.5 + rng.random(shape)
    mask = (rng.random(shape) > 0.2).astype(np.uint8)
    prev = np.zeros((nx + 2, ny + 2, nz + 2))
    prev[1:-1, 1:-1, 1:-1] = (src[0] + src[1] + src[2] + src[3] + src[4] + src[5]
                              + src[6])[1:-1, 1:-1, 1:-1]  # c(t) = sum of g*(t), as fused
    per = np.array(periodic)
    ref = allocate_planes(shape, 7, np.float64)
    conc = np.zeros((nx + 2, ny + 2, nz + 2))
    pull_density(*src, conc)
    fill_scalar_halo(conc, per)
    stream_collide_hybrid(*src, *ref, u[0], u[1], u[2], tau, conc, prev, mask, 0.7)
    out = allocate_planes(shape, 7, np.float64)
    ring = np.zeros((nchunks, 3, ny + 2, nz + 2))
    w = wall_geometry(shape)  # no solid: one run per row
    stream_collide_hybrid_fused(*src, *out, u[0], u[1], u[2], tau, mask, 0.7, per, ring,
                                w.run_ptr, w.run_lo, w.run_hi)
    for a, b in zip(ref, out):
        np.testing.assert_array_equal(a[1:-1, 1:-1, 1:-1], b[1:-1, 1:-1, 1:-1])


def test_rest_plane_probe_sees_nonfinite():
    planes = allocate_planes((4, 5, 6), 7, np.float64)
    for p in planes:
        p[...] = 1.0
    assert fields.rest_plane_sum(planes[0]) == pytest.approx(120.0)
    planes[0][2, 3, 4] = np.nan
    assert not np.isfinite(fields.rest_plane_sum(planes[0]))


def test_rest_plane_bound_probe_keeps_nan_and_finds_the_maximum():
    planes = allocate_planes((4, 5, 6), 7, np.float64)
    planes[0][1:-1, 1:-1, 1:-1] = 0.25
    planes[0][3, 2, 5] = -7.0
    part = np.zeros(4)
    assert fields.rest_plane_absmax(planes[0], part) == 7.0
    planes[0][2, 3, 1] = np.nan  # before larger values, in its slice and in the walk
    planes[0][2, 4, 4] = 9.0
    assert np.isnan(fields.rest_plane_absmax(planes[0], part))
