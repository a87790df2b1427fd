"""transport_lbm: D3Q7 lattice-Boltzmann advection-diffusion of a solute with a
permeable moving membrane (hybrid-regularised collision).

Modules: :mod:`~transport_lbm.lattice` (D3Q7 as data), :mod:`~transport_lbm.collision`
(fused stream-collide kernels, registry ``COLLISIONS``), :mod:`~transport_lbm.boundaries`
(domain faces), :mod:`~transport_lbm.walls` (solid nodes: fluid runs, halfway bounce-back at
the wall links), :mod:`~transport_lbm.membrane_bc` (membrane conditions ``link_flux`` and
``gradient``, registry ``MEMBRANE_SCHEMES``; refill),
:mod:`~transport_lbm.fields` (moments, reductions), :mod:`~transport_lbm.solver`
(:class:`~transport_lbm.solver.TransportSolver`), :mod:`~transport_lbm.stability` (von Neumann
analysis), :mod:`~transport_lbm.analytic`, :mod:`~transport_lbm.config` /
:mod:`~transport_lbm.scenes` / ``__main__`` (stand-alone runs), :mod:`~transport_lbm.participant`
(coupler adapter). The mesh-lattice geometry is :mod:`runtime.geometry`.
"""

from runtime.numba_env import configure_numba_cache

configure_numba_cache()
