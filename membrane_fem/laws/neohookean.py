"""Neo-Hookean membrane law, the 2D incompressible-bulk-material limit (Barthes-Biesel, Diaz &
Dhenin, J. Fluid Mech. 460, 211, 2002), the form used by Grandmaison et al. for capsule damage:

    W = (G_s/2) [ lambda_1**2 + lambda_2**2 - 3 + 1/(lambda_1**2 lambda_2**2) ]
      = (G_s/2) [ I1 - 1 + 1/(1 + I2) ].

Small-strain moduli: shear G_s, area dilatation K_s = 3 G_s, surface Young modulus E_s = 3 G_s
(the capsule-literature convention; a capillary number built on E_s is 1/3 of one built on G_s).
Equibiaxial stretch lambda: T = 2 W1 + 2 lambda**2 W2 = G_s (1 - lambda**-6).
"""

from numba import njit

CODE = 1


@njit(cache=True, nogil=True)
def derivs(I1, I2, G_s, unused):
    """(W, dW/dI1, dW/dI2, d2W/dI1^2, d2W/dI1dI2, d2W/dI2^2) of the neo-Hookean law."""
    j2 = 1.0 + I2
    W = 0.5 * G_s * (I1 - 1.0 + 1.0 / j2)
    return W, 0.5 * G_s, -0.5 * G_s / (j2 * j2), 0.0, 0.0, G_s / (j2 * j2 * j2)


def equibiaxial_tension(lam, G_s, unused=0.0):
    """Analytic equibiaxial Cauchy tension T(lambda)."""
    return G_s * (1.0 - lam**-6)
