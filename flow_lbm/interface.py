"""The flow solver interface: what every storage and decomposition of the D3Q19 solver provides.

Three implementations, one contract (:class:`FlowSolverInterface`), built through
:func:`flow_lbm.parallel.make_solver`:

=================================================  ==========  =====================
class                                              storage     decomposition
=================================================  ==========  =====================
:class:`flow_lbm.solver.FlowSolver`                 dense       one process
:class:`flow_lbm.sparse.SparseFlowSolver`           sparse      one process
:class:`flow_lbm.parallel.DistributedFlowSolver`    either      slabs along x (MPI)
=================================================  ==========  =====================

Storage is how the populations are held (``"dense"``: one padded plane per velocity over the
whole lattice; ``"sparse"``: the fluid nodes and the halo next to them), decomposition how the
lattice is split over processes. Everything outside the solver modules (the scenes, the
coupled flow participant, the command line) uses only what is declared here; the population
buffer and the boundary index arrays are private to the solver modules.

Fields are dense lattice arrays whatever the storage: ``(nx, ny, nz)`` or ``(3, nx, ny,
nz)``, ``velocity`` in float64, zero at solid nodes. For the distributed solver the calls that
return fields are collective and return the global field on every rank; ``force`` and
``tau_field`` are this rank's slab (the arrays its step reads).
"""

from __future__ import annotations

from typing import Optional, Protocol, runtime_checkable

import numpy as np

__all__ = ["FlowSolverInterface", "STORAGES"]

STORAGES = ("dense", "sparse")
"""The population storages (``flow.storage``, ``python -m flow_lbm --storage``)."""


@runtime_checkable
class FlowSolverInterface(Protocol):
    """The public interface of every flow solver.

    Attributes
    ----------
    shape : tuple of int
        Lattice ``(nx, ny, nz)``.
    dtype : numpy.dtype
        Precision of the populations (float64 or float32).
    solid : ndarray bool (nx, ny, nz)
        Solid nodes (global).
    force : ndarray (3, nx, ny, nz) or None
        The force density field the next step adds to ``body_force`` (Guo forcing), written
        in place by the caller (the immersed boundary spreads into it); None when built
        without ``force_field``.
    body_force : ndarray (3,)
        Uniform force density.
    force_magic : float or None
        TRT magic parameter of the nodes marked by :meth:`set_force_magic_box`, None when off.
    time_step : int
        Steps taken; its parity selects the AA layout of the populations.
    threads : int or None
        numba threads of the bulk kernel (settable: the coupled participant raises it for its
        flow-only spin-up).
    storage : str
        ``"dense"`` or ``"sparse"`` (also the layout of :meth:`state_arrays`).
    lattice_updates_per_step : int
        Nodes collided per step (for MLUPS).
    can_level_mass : bool
        Whether :meth:`level_mass` works.
    """

    shape: tuple
    dtype: np.dtype
    solid: np.ndarray
    force: Optional[np.ndarray]
    body_force: np.ndarray
    force_magic: Optional[float]
    time_step: int
    threads: Optional[int]
    storage: str
    lattice_updates_per_step: int
    can_level_mass: bool

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1, velocity_out: Optional[np.ndarray] = None,
             zero_solid: bool = True) -> None:
        """Advance ``n`` steps; ``velocity_out`` (float64 (3, nx, ny, nz), C-contiguous)
        receives the Guo velocity the last step's collision used (0 at solid nodes; at the
        opening faces the bulk formula of what the storage holds there, which differs between
        storages: :meth:`face_velocity` replaces it with the openings' values).
        ``zero_solid=False`` is the caller's promise that the solid nodes of ``velocity_out``
        hold 0 already (an array a step has written before, whose solid nodes nobody wrote
        since): a storage that does not visit them (sparse) then leaves them alone."""

    def initialize(self, density=1.0, velocity=None) -> None:
        """Populations at equilibrium ``f^eq(rho, u - F/(2 rho))`` (even step only)."""

    def set_tau(self, tau_field) -> None:
        """Relaxation time per node (nx, ny, nz), all fluid values > 1/2."""

    @property
    def tau_field(self) -> Optional[np.ndarray]:
        """The relaxation time per node the next step reads (writable in place), or None
        (scalar tau)."""

    def set_force_magic_box(self, box, margin=None) -> None:
        """Mark the nodes of ``box`` (grown by ``margin``, away from walls) for ``force_magic``."""

    def set_field_box(self, box) -> None:
        """The caller's promise that outside ``box`` (half-open index ranges, None: no promise)
        the force field is 0 and the relaxation-time field equals the scalar ``tau``, until
        the next call: a storage may then step the nodes outside with the plain kernel (the
        same bits); it may also ignore the hint."""

    # ------------------------------------------------------------------ fields
    def density(self) -> np.ndarray:
        """rho (nx, ny, nz); 1 at solid nodes; the boundary values at opening faces."""

    def velocity(self, out: Optional[np.ndarray] = None) -> np.ndarray:
        """u (3, nx, ny, nz), Guo velocity; 0 at solid nodes; opening faces: their values."""

    def velocity_box(self, out: np.ndarray, box=None) -> np.ndarray:
        """:meth:`velocity` into ``out`` (float64 (3, nx, ny, nz)) on ``box = ((lo0, hi0),
        (lo1, hi1), (lo2, hi2))`` only (default the whole lattice), without temporaries;
        opening face nodes in the box get their values. Equal to :meth:`velocity` to
        round-off, and bit for bit across storages."""

    def face_velocity(self, out: np.ndarray) -> np.ndarray:
        """Write the opening face nodes' velocities (prescribed / extrapolated, as
        :meth:`velocity` reports them) into ``out``; nothing else is touched."""

    def opening_nodes(self) -> tuple:
        """``(faces, inner)``: index tuples ``(i, j, k)`` of the inlet/outlet face nodes and
        of the inner node each one's extrapolation reads."""

    def needs_mass_levelling(self) -> bool:
        """Whether the lattice has openings and none of them fixes the density, so the
        interior mass drifts unless :meth:`level_mass` holds it."""

    def populations(self) -> np.ndarray:
        """Pre-collision populations f_i(x, t) (19, nx, ny, nz), a copy."""

    def mass(self) -> float:
        """Total mass over the fluid nodes."""

    def interior_mass(self) -> float:
        """sum_i f_i over the fluid nodes that are not opening faces."""

    def interior_nodes(self) -> int:
        """Number of fluid nodes that are not opening faces."""

    def level_mass(self, target: float) -> float:
        """Uniform density shift restoring :meth:`interior_mass` to ``target``; returns it."""

    def check_finite(self) -> None:
        """Raise :class:`runtime.errors.InstabilityError` on a non-finite fluid node."""

    # ------------------------------------------------------------------ state
    def state_arrays(self) -> dict:
        """Everything a bitwise restart needs (copies), in the layout of :attr:`storage`."""

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state_arrays` returned (same scene and storage)."""

    def state_layout(self) -> tuple:
        """``(shape, dtype)`` of ``state_arrays()["populations"]``: what a saved state must
        match to be loaded (checkpoints, the cached spin-up)."""
