"""Two-relaxation-time (TRT) collision with Guo forcing (Ginzburg 2005; Ginzburg, Verhaeghe
& d'Humieres, Commun. Comput. Phys. 3, 427, 2008).

With f^±_i = (f_i ± f_ibar)/2 and the same split of f^eq and of Guo's source S:
f*_i = f_i - omega+ (f+_i - feq+_i) - omega- (f-_i - feq-_i) + (1 - omega+/2) S+_i + (1 - omega-/2) S-_i.
omega+ = 1/tau sets the viscosity nu = c_s^2 (tau - 1/2); omega- = 1/tau- follows from the
magic parameter Lambda = (tau - 1/2)(tau- - 1/2). Lambda = 3/16 (the default) puts half-way
bounce-back walls exactly half-way for Poiseuille flow and makes the steady wall location
independent of the viscosity; Lambda = 1/4 is the other common choice (optimal stability).
"""

from __future__ import annotations

import numpy as np

from ..lattice import D3Q19
from .base import CollisionModel, equilibrium, guo_source


WALL_MAGIC = 3.0 / 16.0
"""Lambda = 3/16: half-way bounce-back walls exactly half way (the solvers' default)."""


def trt_tau_minus(tau, magic):
    """tau- = 1/2 + Lambda/(tau - 1/2)."""
    return 0.5 + magic / (np.asarray(tau, dtype=float) - 0.5)


class TRT(CollisionModel):
    name = "trt"
    kernel_key = "trt"

    def rates(self, tau, magic):
        return 1.0 / tau, 1.0 / float(trt_tau_minus(tau, magic))

    def collide(self, f, force, tau, magic, lattice=D3Q19):
        rho, u = self.moments(f, force, lattice)
        feq = equilibrium(rho, u, lattice)
        sp, sm = guo_source(u, force, lattice)
        opp = lattice.opposite
        wp = 1.0 / np.asarray(tau, dtype=float)
        wm = 1.0 / trt_tau_minus(tau, magic)
        fp, fm = 0.5 * (f + f[opp]), 0.5 * (f - f[opp])
        ep, em = 0.5 * (feq + feq[opp]), 0.5 * (feq - feq[opp])
        return f - wp * (fp - ep) - wm * (fm - em) + (1 - 0.5 * wp) * sp + (1 - 0.5 * wm) * sm
