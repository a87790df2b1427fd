"""Skalak law (Skalak, Tozeren, Zarda & Chien, Biophys. J. 13, 245, 1973; the study's eqn (2)).

    W = (G_s/4) [ I1**2 + 2 I1 - 2 I2 + C I2**2 ],    K_s = (1 + 2C) G_s (area dilatation modulus),

small-strain Young modulus E_s = 2 G_s (1 + 2C)/(1 + C) (=3 G_s at C = 1).
Equibiaxial stretch lambda (I1 = 2 lambda**2 - 2, I2 = lambda**4 - 1): Cauchy tension
T = 2 W1 + 2 lambda**2 W2 = G_s (lambda**2 - 1) [1 + C lambda**2 (lambda**2 + 1)].
"""

from numba import njit

CODE = 0


@njit(cache=True, nogil=True)
def derivs(I1, I2, G_s, C):
    """(W, dW/dI1, dW/dI2, d2W/dI1^2, d2W/dI1dI2, d2W/dI2^2) of the Skalak law."""
    W = 0.25 * G_s * (I1 * I1 + 2.0 * I1 - 2.0 * I2 + C * I2 * I2)
    return W, 0.5 * G_s * (I1 + 1.0), 0.5 * G_s * (C * I2 - 1.0), 0.5 * G_s, 0.0, 0.5 * G_s * C


def equibiaxial_tension(lam, G_s, C):
    """Analytic equibiaxial Cauchy tension T(lambda) (force per current length)."""
    l2 = lam * lam
    return G_s * (l2 - 1.0) * (1.0 + C * l2 * (l2 + 1.0))
