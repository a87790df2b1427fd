"""Registry of the membrane's 2D hyperelastic laws W(I1, I2).

Invariants (Skalak et al. 1973; the study's eqn (2)): with lambda_1, lambda_2 the principal stretches
of a triangle relative to its reference shape,

    I1 = lambda_1**2 + lambda_2**2 - 2 = tr(C) - 2,    I2 = lambda_1**2 lambda_2**2 - 1 = det(C) - 1,

C the in-plane right Cauchy-Green tensor. Every law supplies, for the numba kernels and the
scikit-fem backend alike, one scalar function ``derivs(I1, I2, p0, p1) -> (W, W1, W2, W11, W12,
W22)`` (energy per reference area and its first and second partial derivatives), compiled with
numba, and an integer ``code`` the fused kernels dispatch on (:func:`law_derivs`).
Adding a law: write ``laws/<name>.py`` with ``derivs`` and ``equibiaxial_tension``, give it the next
code, register it below and add its branch to :func:`law_derivs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from runtime.errors import CaseError

from . import neohookean, skalak

__all__ = ["Law", "LAWS", "get_law", "law_derivs", "principal_tensions"]


@dataclass(frozen=True)
class Law:
    """A registered law.

    Attributes
    ----------
    name : str
        Registry key (the case file's ``membrane.law``).
    code : int
        Integer the numba kernels dispatch on.
    params : tuple[float, float]
        (G_s, C) for Skalak, (G_s, 0) for neo-Hookean.
    derivs : callable
        numba function (I1, I2, p0, p1) -> (W, W1, W2, W11, W12, W22).
    equibiaxial_tension : callable
        Analytic Cauchy tension T(lambda) (force per current length) under equibiaxial stretch.
    """

    name: str
    code: int
    params: tuple
    derivs: Callable
    equibiaxial_tension: Callable

    @property
    def params_array(self) -> np.ndarray:
        return np.array(self.params, dtype=np.float64)


_FACTORIES = {
    "skalak": (skalak.CODE, skalak.derivs, skalak.equibiaxial_tension, lambda G_s, C: (G_s, C)),
    "neohookean": (neohookean.CODE, neohookean.derivs, neohookean.equibiaxial_tension,
                   lambda G_s, C: (G_s, 0.0)),
}
LAWS = tuple(_FACTORIES)


def get_law(name: str, G_s: float = 1.0, C: float = 1.0) -> Law:
    """Build the registered law ``name`` with shear modulus ``G_s`` (and Skalak's ``C``)."""
    if name not in _FACTORIES:
        raise CaseError(f"membrane.law: unknown law {name!r}; registered: {', '.join(LAWS)}")
    if not G_s > 0.0:
        raise CaseError(f"membrane.G_s: must be > 0, got {G_s}")
    code, derivs, tension, params = _FACTORIES[name]
    p = params(float(G_s), float(C))
    return Law(name, code, p, derivs, lambda lam, _p=p, _t=tension: _t(lam, *_p))


@njit(cache=True, nogil=True)
def law_derivs(code, I1, I2, p0, p1):
    """Dispatch to the law with integer ``code``: (W, W1, W2, W11, W12, W22) at (I1, I2)."""
    if code == 0:
        return skalak.derivs(I1, I2, p0, p1)
    return neohookean.derivs(I1, I2, p0, p1)


@njit(cache=True, nogil=True)
def principal_tensions(code, I1, I2, p0, p1):
    """Principal stretches and Cauchy tensions of one triangle (the study's eqn (4)).

    tau_1 = (1/lambda_2) dW/dlambda_1 = 2 (lambda_1/lambda_2) (W1 + W2 lambda_2**2), and 1 <-> 2;
    lambda_{1,2}**2 are the eigenvalues of C: (trC +- sqrt(trC**2 - 4 detC))/2.
    Returns (lambda_1, lambda_2, tau_1, tau_2) with lambda_1 >= lambda_2.
    """
    tr = I1 + 2.0
    det = I2 + 1.0
    disc = tr * tr - 4.0 * det
    if disc < 0.0:
        disc = 0.0
    s = np.sqrt(disc)
    l1 = np.sqrt(0.5 * (tr + s))
    l2 = np.sqrt(max(0.5 * (tr - s), 0.0))
    out = law_derivs(code, I1, I2, p0, p1)
    W1 = out[1]
    W2 = out[2]
    t1 = 2.0 * (l1 / l2) * (W1 + W2 * l2 * l2)
    t2 = 2.0 * (l2 / l1) * (W1 + W2 * l1 * l1)
    return l1, l2, t1, t2
