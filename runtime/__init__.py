"""runtime: the infrastructure every solver and the coupler share.

Lightweight on import (no MPI, no numba): error types (:mod:`runtime.errors`), case-file
validation (:mod:`runtime.caseio`), run folders, HDF5/XDMF output and diagnostics
(:mod:`runtime.output`), atomic checkpoints (:mod:`runtime.checkpoint`), terminal progress
(:mod:`runtime.progress`), numba's cache and thread settings (:mod:`runtime.numba_env`) and
the mesh-lattice geometry both lattice solvers use (:mod:`runtime.geometry`, numba kernels
compiled on first call). Nothing here imports a solver or the coupler.
"""

from runtime.numba_env import configure_numba_cache

configure_numba_cache()
