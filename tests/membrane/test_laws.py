"""Law registry: derivatives against finite differences, equibiaxial tension, small-strain moduli."""

import numpy as np
import pytest

from membrane_fem.laws import LAWS, get_law, principal_tensions


def _params(name):
    return {"skalak": [(1.0, 0.5), (1.0, 1.0), (2.0, 10.0)], "neohookean": [(1.5, 0.0)]}[name]


def _cases():
    return [(n, G, C) for n in LAWS for (G, C) in _params(n)]


@pytest.mark.parametrize("name,G,C", _cases())
def test_derivatives_fd(name, G, C, rng):
    law = get_law(name, G, C)
    h = 1e-6
    for I1, I2 in rng.uniform(-0.3, 1.5, size=(5, 2)):
        W, W1, W2, W11, W12, W22 = law.derivs(I1, I2, *law.params)
        f = lambda a, b: law.derivs(a, b, *law.params)
        assert W1 == pytest.approx((f(I1 + h, I2)[0] - f(I1 - h, I2)[0]) / (2 * h), rel=1e-7, abs=1e-9)
        assert W2 == pytest.approx((f(I1, I2 + h)[0] - f(I1, I2 - h)[0]) / (2 * h), rel=1e-7, abs=1e-9)
        assert W11 == pytest.approx((f(I1 + h, I2)[1] - f(I1 - h, I2)[1]) / (2 * h), rel=1e-6, abs=1e-8)
        assert W12 == pytest.approx((f(I1, I2 + h)[1] - f(I1, I2 - h)[1]) / (2 * h), rel=1e-6, abs=1e-8)
        assert W22 == pytest.approx((f(I1, I2 + h)[2] - f(I1, I2 - h)[2]) / (2 * h), rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("name,G,C", _cases())
def test_equibiaxial_tension_is_energy_derivative(name, G, C):
    """T = (1/(2 lambda)) dW(lambda, lambda)/dlambda, and eqn (4) gives the same."""
    law = get_law(name, G, C)
    Wl = lambda lam: law.derivs(2 * lam**2 - 2, lam**4 - 1, *law.params)[0]
    for lam in (0.8, 1.0, 1.1, 1.5, 2.5):
        h = 1e-6
        T_fd = (Wl(lam + h) - Wl(lam - h)) / (2 * h) / (2 * lam)
        assert law.equibiaxial_tension(lam) == pytest.approx(T_fd, rel=1e-7, abs=1e-9)
        l1, l2, t1, t2 = principal_tensions(law.code, 2 * lam**2 - 2, lam**4 - 1, *law.params)
        assert t1 == pytest.approx(law.equibiaxial_tension(lam), rel=1e-6, abs=1e-9)
        assert t2 == pytest.approx(t1, rel=1e-6, abs=1e-9)


def test_small_strain_moduli():
    """Area modulus K_s: T = K_s (lambda^2 - 1) + O(eps^2); Skalak K_s = (1+2C)G_s, neo-Hookean 3G_s."""
    eps = 1e-6
    lam = np.sqrt(1 + eps)
    sk = get_law("skalak", 2.0, 1.5)
    assert sk.equibiaxial_tension(lam) / eps == pytest.approx((1 + 2 * 1.5) * 2.0, rel=1e-5)
    nh = get_law("neohookean", 2.0)
    assert nh.equibiaxial_tension(lam) / eps == pytest.approx(3 * 2.0, rel=1e-5)


def test_neohookean_young_modulus_is_3G():
    """Uniaxial tension (lambda_2 free, tau_2 = 0): small-strain tau_1 / eps_1 = E_s = 3 G_s."""
    from scipy.optimize import brentq

    law = get_law("neohookean", 1.0)
    eps = 1e-5
    l1 = 1 + eps

    def tau(l2, which):
        return principal_tensions(law.code, l1**2 + l2**2 - 2, (l1 * l2) ** 2 - 1, *law.params)[which]

    l2 = brentq(lambda l2: tau(l2, 3), 0.9, 1.0 - 1e-9)
    assert tau(l2, 2) / eps == pytest.approx(3.0, rel=1e-4)


def test_unknown_law():
    from runtime.errors import CaseError

    with pytest.raises(CaseError, match="registered"):
        get_law("mooney")
