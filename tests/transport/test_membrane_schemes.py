"""Both membrane schemes on a case with an exact lattice answer: steady diffusion through a
permeable slab between two Dirichlet walls (1-D, piecewise-linear profile with jumps j/P at the
two membranes). Linear profiles make every extrapolation of the gradient scheme exact and the
series resistance of the link-flux scheme exact, for any cut fraction b (here 0.3 and 0.7 from
either side, both branches of eq. G3), so both must reproduce it to round-off; this pins the
D3Q7 coefficients (D, the sign of alpha, the b-terms)."""

import numpy as np
import pytest

from transport_lbm.membrane_bc import MEMBRANE_SCHEMES
from transport_lbm.solver import TransportSolver

NX, X1, X2 = 20, 6.3, 13.7
D_OUT, D_IN, P = 0.1, 0.05, 0.02


def _box(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    p = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=float)
    t = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [2, 3, 7], [2, 7, 6], [1, 2, 6], [1, 6, 5], [0, 4, 7], [0, 7, 3]])
    return p, t


def _exact(x):
    """Walls c = 1 at x = -1/2, c = 0 at x = NX - 1/2 (half-way), slab X1 < x < X2 inside."""
    j = 1.0 / ((X1 + 0.5) / D_OUT + (X2 - X1) / D_IN + (NX - 0.5 - X2) / D_OUT + 2.0 / P)
    c2 = 1.0 - j * (X1 + 0.5) / D_OUT - j / P
    c4 = c2 - j * (X2 - X1) / D_IN - j / P
    return np.where(x < X1, 1.0 - j * (x + 0.5) / D_OUT,
                    np.where(x < X2, c2 - j * (x - X1) / D_IN, c4 - j * (x - X2) / D_OUT))


def test_registry_has_both_schemes():
    assert set(MEMBRANE_SCHEMES) == {"link_flux", "gradient"}
    assert MEMBRANE_SCHEMES["link_flux"].conservative
    assert not MEMBRANE_SCHEMES["gradient"].conservative


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
@pytest.mark.parametrize("membrane", ["link_flux", "gradient"])
def test_steady_slab_is_exact(membrane, collision):
    """Measured max error 8e-14 (all four combinations); tolerance 1e-9."""
    p, t = _box((X1, -10.3, -10.3), (X2, 14.3, 14.3))
    s = TransportSolver((NX, 4, 4), D_OUT, D_IN, collision=collision, membrane=membrane,
                        boundaries={"x-": ("fixed", 1.0), "x+": ("fixed", 0.0)})
    s.set_membrane(p, t, P)
    assert s.flags[:, 1, 1].sum() == 7
    s.set_concentration(0.5)
    s.step(30_000)
    c = s.concentration()
    np.testing.assert_allclose(c, np.broadcast_to(_exact(np.arange(NX))[:, None, None], c.shape),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("refill, want", [("linear", 3.0), ("nearest", 2.8)])
def test_refill_of_a_flipped_node_from_its_new_side(refill, want):
    # c = x on a 6 x 3 x 3 box, the node (3, 1, 1) just flipped to the side x <= 3: along -x the
    # linear refill extrapolates 2 c(2) - c(1) = 3 (the profile, exact), the nearest takes
    # c(2) = 2; along +-y, +-z the neighbours (3, ., .) give 3 either way (no second node on
    # the side); the refill is the mean of the five estimates, at rest the equilibrium
    from transport_lbm.membrane_bc import refill_flipped

    shape = (6, 3, 3)
    c = np.broadcast_to(np.arange(6.0)[:, None, None], shape)
    planes = tuple(np.zeros((8, 5, 5)) for _ in range(7))
    planes[0][1:-1, 1:-1, 1:-1] = c
    flags = np.zeros(shape, bool)
    flags[:4] = True
    changed = np.zeros(shape, bool)
    changed[3, 1, 1] = True
    u = np.zeros(shape)
    refill_flipped(planes, np.array([[3, 1, 1]], dtype=np.int64), changed, flags, u, u, u,
                   refill == "linear")
    got = [p[4, 2, 2] for p in planes]
    assert sum(got) == pytest.approx(want, rel=1e-14)
    assert got[0] == pytest.approx(0.25 * want) and got[1] == pytest.approx(0.125 * want)
