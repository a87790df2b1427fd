"""coupler: the co-simulation driver.

The interface contract (:mod:`coupler.contract`), the participant base class
(:mod:`coupler.participant`), the data transports (:mod:`coupler.transports`: in-process and
MPI), launching (:mod:`coupler.launch`), restarts (:mod:`coupler.restart`), record/replay
(:mod:`coupler.record`), the study's dimensionless groups (:mod:`coupler.groups`) and the
sweep driver (:mod:`coupler.sweep`). The infrastructure it shares with the solvers (errors,
case I/O, output, checkpoints, progress, numba settings, mesh-lattice geometry) is the
:mod:`runtime` package, one layer below.
"""

from runtime.numba_env import configure_numba_cache

configure_numba_cache()
