"""The reference study's own uptake validation (its sec. 3.3, Figs. 4-5), at its parameters:
a sphere of radius a = 10 with membrane permeability P = 3e-4 and inner diffusivity
D = 7.81e-4 (D3Q7: tau = 4 D + 1/2 = 0.50312, close to 1/2), outside held at c_inf = 1, fixed
and carried by a uniform flow, against the series of Crank sec. 6.3 with L = P a / D = 3.84
(the study prints L = P/D; tests/data/README.md). Samples at t D/a^2 = 0.02, 0.05, 0.1,
0.2, 0.3 (c-bar 0.16 to 0.85). The study gives no speed for the moving sphere: u = 5e-4
carries it 19 lattice units (about its diameter) over the curve. Figures:
docs/validation/paper_validations.md."""

import numpy as np
import pytest

from tests.validation.test_transport_sphere import run_sphere

P, D, A = 3e-4, 7.81e-4, 10.0
L = P * A / D
FRACTIONS = (0.02, 0.05, 0.1, 0.2, 0.3)


@pytest.mark.slow
def test_fixed_sphere_at_paper_parameters():
    """Fixed sphere: max relative error of c-bar over the curve below 3 % (measured 2.26 %, at
    the first sample; 0.03 % at the last)."""
    steps, cbar, ref = run_sphere(A, L, d_in=D, fractions=FRACTIONS, refinement=4)
    err = np.abs(cbar / ref - 1)
    print("fixed", steps, cbar, ref, err)
    assert err.max() < 0.03
    assert err[-1] < 0.005


@pytest.mark.slow
def test_moving_sphere_at_paper_parameters():
    """Moving sphere, u = 5e-4: max relative error below 5 % (measured 3.94 % at the first
    sample, 0.15 % at the last). At u = 2e-3 (cell Peclet u/D = 2.6) the first-order refill of
    the nodes that change side gives 5.2 % (docs/validation/paper_validations.md)."""
    steps, cbar, ref = run_sphere(A, L, d_in=D, speed=5e-4, fractions=FRACTIONS, refinement=4)
    err = np.abs(cbar / ref - 1)
    print("moving", steps, cbar, ref, err)
    assert err.max() < 0.05
    assert err[-1] < 0.01
