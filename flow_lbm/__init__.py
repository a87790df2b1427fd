"""flow_lbm: D3Q19 lattice-Boltzmann flow solver (BGK/TRT, Guo forcing, Bouzidi walls,
non-equilibrium-extrapolation inlets/outlets, immersed-boundary operators)."""

from runtime.numba_env import configure_numba_cache

configure_numba_cache()
