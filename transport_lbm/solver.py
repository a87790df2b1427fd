"""The transport solver: state and step sequence of the D3Q7 advection-diffusion lattice Boltzmann
scheme with a permeable membrane. Numerics live in the kernel modules; this class only holds the
arrays and calls the kernels in order.

One step (state: post-collision populations at t):

1. with solid nodes: halfway bounce-back at the wall links (:mod:`transport_lbm.walls`, one
   loop over the compact link list);
2. fill the domain-face halos (:mod:`transport_lbm.boundaries`);
3. rewrite the populations pulled across the membrane (:mod:`transport_lbm.membrane_bc`);
4. pull-stream and collide over the fluid runs only (:mod:`transport_lbm.collision`; the hybrid
   kernel pulls the concentration ``c(t+1)`` for its finite differences one x-slice ahead, in
   the same pass); solid nodes are never computed and hold 0;
5. optionally reset the outside to a reservoir concentration;
6. with a window (:meth:`TransportSolver.set_window`, :mod:`transport_lbm.window`): steps 4-5
   run over the window's fluid runs only, and its Dirichlet layer is reset to the inflow
   equilibrium.
"""

from __future__ import annotations

import numba
import numpy as np

from runtime.numba_env import numba_threads
from runtime.errors import CaseError, InstabilityError
from runtime.geometry import mesh_lattice_geometry
from transport_lbm import fields
from transport_lbm.boundaries import FACE_KINDS, FACES, fill_halo
from transport_lbm.collision import COLLISIONS
from transport_lbm.lattice import D3Q7
from transport_lbm.membrane_bc import (DEFAULT_REFILL, DEFAULT_SCHEME, MEMBRANE_SCHEMES, REFILLS,
                                       link_coefficients, link_wall_velocity, refill_flipped)
from transport_lbm.storage import allocate_planes
from transport_lbm.walls import bounce_back, nodes_abs_max, solid_abs_max, wall_geometry
from transport_lbm.window import box_difference, clip_runs, set_equilibrium_at, shell_nodes

__all__ = ["TransportSolver", "tau_from_diffusivity"]


def tau_from_diffusivity(d: float) -> float:
    """Relaxation time of D3Q7 for diffusivity ``d``: ``tau = d / c_s^2 + 1/2 = 4 d + 1/2``."""
    return float(d) / D3Q7.cs2 + 0.5


class TransportSolver:
    """D3Q7 lattice-Boltzmann solver of ``dc/dt + u . grad c = div(D grad c)`` with a permeable
    membrane (flux law ``j = P (c+ - c-)``).

    Parameters
    ----------
    shape : tuple of int
        Lattice shape (nx, ny, nz).
    diffusivity : float
        Diffusivity outside the membrane (everywhere when there is no membrane), lattice units.
    diffusivity_inside : float, optional
        Diffusivity inside the membrane (default: ``diffusivity``).
    collision : {"hybrid", "bgk"}
        Collision scheme (registry :data:`transport_lbm.collision.COLLISIONS`).
    beta : float
        Hybrid scheme: weight of the projected first moment, in [0, 1].
    boundaries : dict, optional
        Face name (``"x-"``, ``"x+"``, ..., ``"z+"``) -> ``kind`` or ``(kind, value)`` with kind in
        ``periodic``, ``zero_flux``, ``fixed``, ``inflow``, ``outflow``; missing faces are periodic.
    dtype : numpy dtype
        float64 (default) or float32 for populations, velocity and relaxation times.
    membrane : {"link_flux", "gradient"}
        Membrane scheme (registry :data:`transport_lbm.membrane_bc.MEMBRANE_SCHEMES`).
    reservoir : float, optional
        If given, the outside of the membrane is held at this concentration (a well-mixed
        reservoir: outside nodes are reset to equilibrium after every step and the outside
        diffusion resistance is dropped from the link flux).
    check_interval : int
        Steps between checks for non-finite values (counted across :meth:`step` calls); 0 or
        less: check at the end of every call instead.
    threads : int, optional
        numba threads for the step kernels. Default: 1 below ``SMALL_DOMAIN`` nodes (where waking
        a second thread for each of the few kernels of a step costs more than it saves: 4x
        measured for 24^3 on a busy 2-core machine), numba's default otherwise.
    solid : ndarray of bool (nx, ny, nz), optional
        Solid nodes (walls): no solute in them (exactly 0, never computed), zero flux through
        the walls, halfway between a fluid node and its solid neighbour (halfway bounce-back,
        :mod:`transport_lbm.walls`). Face boundaries act only on the fluid nodes of a face
        (in a cross-slot box, the inlet and outlet openings).
    refill : {"linear", "nearest"}
        How a node the moving membrane passes over gets its concentration from its new side
        (:func:`transport_lbm.membrane_bc.refill_flipped`): linear extrapolation (default) or
        the neighbours' values.
    """

    SMALL_DOMAIN = 200_000
    #: The blow-up check stops a run whose ``|c|`` passes this factor times the largest initial
    #: or boundary concentration (:meth:`_set_bound`).
    BOUND_FACTOR = 10.0

    def __init__(self, shape, diffusivity: float, diffusivity_inside: float | None = None, *,
                 collision: str = "hybrid", beta: float = 0.95, boundaries: dict | None = None,
                 dtype=np.float64, membrane: str = DEFAULT_SCHEME, reservoir: float | None = None,
                 check_interval: int = 100, threads: int | None = None, solid=None,
                 refill: str = DEFAULT_REFILL):
        self.shape = tuple(int(n) for n in shape)
        if len(self.shape) != 3 or min(self.shape) < 2:
            raise CaseError(f"shape: need three sizes >= 2, got {shape}")
        if collision not in COLLISIONS:
            raise CaseError(f"collision: unknown scheme {collision!r}, choose from {sorted(COLLISIONS)}")
        if membrane not in MEMBRANE_SCHEMES:
            raise CaseError(f"membrane: unknown scheme {membrane!r}, choose from {sorted(MEMBRANE_SCHEMES)}")
        if refill not in REFILLS:
            raise CaseError(f"refill: unknown refill {refill!r}, choose from {', '.join(REFILLS)}")
        self.refill = refill
        if not 0.0 <= beta <= 1.0:
            raise CaseError(f"beta: must lie in [0, 1], got {beta}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise CaseError(f"dtype: float64 or float32, got {self.dtype}")
        self.d_out = float(diffusivity)
        self.d_in = float(diffusivity if diffusivity_inside is None else diffusivity_inside)
        for key, d in (("diffusivity", self.d_out), ("diffusivity_inside", self.d_in)):
            if not d > 0.0:
                raise CaseError(f"{key}: must be positive, got {d}")
        self.scheme = COLLISIONS[collision]
        self._membrane = MEMBRANE_SCHEMES[membrane]
        self.beta = float(beta)
        self.reservoir = None if reservoir is None else float(reservoir)
        self.check_interval = int(check_interval)
        nodes = int(np.prod(self.shape)) if len(self.shape) == 3 else 0
        self.threads = (int(threads) if threads is not None
                        else (1 if nodes < self.SMALL_DOMAIN else numba.config.NUMBA_NUM_THREADS))
        self._set_boundaries(boundaries or {})
        self.walls = wall_geometry(self.shape, solid, self._periodic)
        self.solid = self.walls.solid

        nx, ny, nz = self.shape
        self._src = allocate_planes(self.shape, 7, self.dtype)
        self._dst = allocate_planes(self.shape, 7, self.dtype, stagger=1)
        self.u = self._u_own = np.zeros((3, nx, ny, nz), dtype=self.dtype)
        self._velocity_calls = 0
        self.tau = np.full(self.shape, tau_from_diffusivity(self.d_out), dtype=self.dtype)
        self.flags = np.zeros(self.shape, dtype=np.bool_)
        self._keep = self._keep_of = None
        self._bound = np.inf
        self._probe = np.zeros(nx)
        self._fd_mask = np.ones(self.shape, dtype=np.uint8)
        if self.scheme.needs_density:
            # per-thread three-slice ring of c(t+1) for the fused hybrid kernel
            self._ring = np.zeros((max(1, min(self.threads, numba.config.NUMBA_NUM_THREADS)), 3,
                                   ny + 2, nz + 2), dtype=self.dtype)
        self._clear_links()
        self._update_fd_mask()
        self.step_count = 0
        self._last_inflow = 0.0
        self.positions = None
        self.triangles = None
        self.window = None  # (lo, hi, value) or None: the whole box
        self._runs = (self.walls.run_ptr, self.walls.run_lo, self.walls.run_hi)
        self._shell = None

    # ------------------------------------------------------------------ set-up
    def _set_boundaries(self, boundaries: dict) -> None:
        kinds = np.zeros(6, dtype=np.int64)
        values = np.zeros(6, dtype=np.float64)
        for name in boundaries:
            if name not in FACES:
                raise CaseError(f"boundaries.{name}: unknown face, choose from {FACES}")
        for f, name in enumerate(FACES):
            spec = boundaries.get(name, "periodic")
            kind, value = (spec, 0.0) if isinstance(spec, str) else (spec[0], float(spec[1]))
            if kind not in FACE_KINDS:
                raise CaseError(f"boundaries.{name}: unknown kind {kind!r}, choose from {sorted(FACE_KINDS)}")
            kinds[f] = FACE_KINDS[kind]
            values[f] = value
        for a in range(3):
            if (kinds[2 * a] == 0) != (kinds[2 * a + 1] == 0):
                raise CaseError(f"boundaries.{FACES[2 * a]}: periodic faces come in pairs "
                                f"({FACES[2 * a]} and {FACES[2 * a + 1]})")
        self._kinds, self._values = kinds, values
        self._periodic = np.array([kinds[2 * a] == 0 for a in range(3)])

    def _clear_links(self) -> None:
        self._link_nodes = np.zeros((0, 3), dtype=np.int64)
        self._link_dirs = np.zeros(0, dtype=np.int64)
        self._link_coef = np.zeros(0)
        self._link_uw = np.zeros(0)
        self._link_inside = np.zeros(0, dtype=np.bool_)
        self._link_work = np.zeros(0)
        self._membrane_args = ()
        self.cuts = None

    def _update_fd_mask(self, old_cuts=None) -> None:
        """Finite differences off (0) on non-periodic faces and at nodes with a cut link; with
        ``old_cuts`` only the nodes of the old and new cuts are touched."""
        m = self._fd_mask
        if old_cuts is None:
            m[...] = 1
            for a in range(3):
                if not self._periodic[a]:
                    sl = [slice(None)] * 3
                    sl[a] = 0
                    m[tuple(sl)] = 0
                    sl[a] = -1
                    m[tuple(sl)] = 0
            if self.walls.nlinks:
                # centred differences would read the solid neighbour
                m[tuple(self.walls.link_fluid_nodes().T)] = 0
                m[self.solid] = 0
            self._fd_base = m.copy()
        elif len(old_cuts):
            idx = tuple(old_cuts.node.T)
            m[idx] = self._fd_base[idx]
        if self.cuts is not None and len(self.cuts):
            m[tuple(self.cuts.node.T)] = 0

    def set_concentration(self, conc, with_gradient: bool = False) -> None:
        """Initialise the populations at equilibrium with concentration ``conc``.

        Parameters
        ----------
        conc : ndarray (nx, ny, nz) or float
        with_gradient : bool
            Add the first-order Chapman-Enskog non-equilibrium
            ``g_i^neq = -w_i tau c_i . grad c`` (centred differences), which removes the O(dx)
            start-up error of a smooth initial field.
        """
        c = np.broadcast_to(np.asarray(conc, dtype=np.float64), self.shape)
        u = self.u.astype(np.float64)
        fields.set_equilibrium(self._src, c, u[0], u[1], u[2])
        if with_gradient:
            tau = self.tau.astype(np.float64)
            for a in range(3):
                g = np.gradient(c, axis=a)
                if self._periodic[a]:
                    g = 0.5 * (np.roll(c, -1, axis=a) - np.roll(c, 1, axis=a))
                neq = -0.125 * tau * g
                self._src[1 + 2 * a][1:-1, 1:-1, 1:-1] += neq
                self._src[2 + 2 * a][1:-1, 1:-1, 1:-1] -= neq
        if self.solid is not None:
            for p in range(7):
                self._src[p][1:-1, 1:-1, 1:-1][self.solid] = 0.0
        self._set_bound(float(np.max(np.abs(c))) if c.size else 0.0)
        self._check_finite("initial concentration", full=True)

    def _set_bound(self, c_max: float) -> None:
        """The bound of the blow-up check: ``BOUND_FACTOR`` times the largest concentration
        of the initial field, the fixed/inflow faces and the reservoir. Without sources the
        advection-diffusion equation keeps ``|c|`` below that largest value (maximum
        principle); the schemes overshoot it by far less than the factor, while an unstable
        mode passes it long before it overflows."""
        vals = [c_max, abs(self.reservoir or 0.0)]
        vals += [abs(v) for kd, v in zip(self._kinds, self._values) if kd == 2]
        scale = max(v for v in vals if np.isfinite(v)) if any(np.isfinite(vals)) else 0.0
        self._bound = self.BOUND_FACTOR * scale if scale > 0 else np.inf

    def set_velocity(self, u, borrow: bool = False) -> None:
        """Store the advecting velocity field.

        Parameters
        ----------
        u : ndarray (3, nx, ny, nz) or sequence of 3 float (uniform)
        borrow : bool
            Use ``u`` itself instead of a copy when it is a C-contiguous float64 field and the
            solver is float64 (the coupler's inputs: a shared-memory slot is then read in
            place). The caller keeps ``u`` unchanged until the next :meth:`set_velocity`.

        Raises
        ------
        CaseError
            Wrong shape, or ``|u| > 1/4`` (negative D3Q7 equilibria) on the first call (the
            case's velocity).
        InstabilityError
            ``|u| > 1/4`` or a non-finite velocity on a later call (the advecting flow blew
            up). The bound is checked on the first call and then every ``check_interval`` calls
            (a full pass over the field otherwise costs as much as copying it; a violation
            between checks makes the populations blow up, which the finiteness check reports).
        """
        if (borrow and isinstance(u, np.ndarray) and u.dtype == np.float64 == self.dtype
                and u.shape == (3,) + self.shape and u.flags.c_contiguous):
            self.u = u
        else:
            u = np.asarray(u, dtype=np.float64)
            self.u = self._u_own  # stop reading a borrowed field
            if u.shape == (3,):
                self.u[...] = u[:, None, None, None]
            elif u.shape == (3,) + self.shape:
                self.u[...] = u
            else:
                raise CaseError(f"flow.velocity: expected shape {(3,) + self.shape}, got {u.shape}")
        k = self.check_interval
        if self._velocity_calls == 0 or k <= 0 or self._velocity_calls % k == 0:
            m = fields.max_abs(self.u)
            if not m <= 0.25:
                if self._velocity_calls == 0:
                    raise CaseError(f"flow.velocity: max |u_i| = {m:.3g} > 1/4 makes the D3Q7 "
                                    "linear equilibrium negative (or is not finite)")
                bad = np.abs(self.u)
                a, i, j, k = (int(v) for v in np.unravel_index(
                    np.argmax(np.where(np.isfinite(bad), bad, np.inf)), bad.shape))
                raise InstabilityError("transport input flow.velocity", self.step_count,
                                       f"lattice node ({i}, {j}, {k})",
                                       f"u_{'xyz'[a]} = {self.u[a, i, j, k]:.3g}, |u_i| <= 1/4 "
                                       "needed (the advecting flow blew up)")
        self._velocity_calls += 1

    def set_membrane(self, positions, triangles, permeability, velocities=None) -> None:
        """Place (or move) the membrane.

        Computes the inside flags and cut links (:func:`runtime.geometry.mesh_lattice_geometry`),
        the diffusivity field, the link-flux coefficients, and refills the nodes that changed side
        since the previous call.

        Parameters
        ----------
        positions : ndarray (N, 3)
            Node positions in lattice coordinates.
        triangles : ndarray (M, 3)
            Closed, counter-clockwise (from outside) triangles.
        permeability : float or ndarray (M,)
            Permeability P per triangle (lattice units, length per time).
        velocities : ndarray (N, 3), optional
            Membrane node velocities (moving-wall term); zero if omitted.
        """
        with numba_threads(self.threads):
            self._set_membrane(positions, triangles, permeability, velocities)

    def _set_membrane(self, positions, triangles, permeability, velocities) -> None:
        # a copy: the next call compares with these, and the caller may reuse its array
        # (the coupler's receive buffer)
        positions = np.array(positions, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        perm = np.broadcast_to(np.asarray(permeability, dtype=np.float64), (triangles.shape[0],))
        if np.any(perm < 0) or not np.all(np.isfinite(perm)):
            raise CaseError("membrane.permeability: must be finite and >= 0")
        old_flags, old_cuts, old_positions = self.flags, self.cuts, self.positions
        had_membrane = self.positions is not None
        flags, cuts = mesh_lattice_geometry(positions, triangles, self.shape)
        self.flags = flags
        self.cuts = cuts
        self.positions, self.triangles = positions, triangles
        tau_in, tau_out = tau_from_diffusivity(self.d_in), tau_from_diffusivity(self.d_out)
        if had_membrane:
            # only the union of the old and new bounding boxes can change
            both = np.concatenate([old_positions, positions])
            lo = np.clip(np.floor(both.min(axis=0)).astype(int) - 1, 0, None)
            hi = np.minimum(np.ceil(both.max(axis=0)).astype(int) + 2, self.shape)
            box = tuple(slice(a, b) for a, b in zip(lo, hi))
            changed = self._changed
            changed[box] = old_flags[box] != flags[box]
            flipped = (np.argwhere(changed[box]) + lo).astype(np.int64)
            if len(flipped):
                self.tau[tuple(flipped.T)] = np.where(flags[tuple(flipped.T)], tau_in, tau_out)
        else:
            self._changed = np.zeros(self.shape, dtype=np.bool_)
            self.tau[...] = np.where(flags, tau_in, tau_out)
        d_node = np.where(cuts.inside, self.d_in, self.d_out)
        d_other = np.where(cuts.inside, self.d_out, self.d_in)
        if self.reservoir is not None:
            d_node = np.where(cuts.inside, d_node, np.inf)
            d_other = np.where(cuts.inside, np.inf, d_other)
        nq = np.abs(cuts.normal[np.arange(len(cuts)), cuts.axis])
        self._link_coef = link_coefficients(nq, cuts.b, perm[cuts.triangle], d_node, d_other)
        if velocities is None:
            self._link_uw = np.zeros(len(cuts))
        else:
            v = np.ascontiguousarray(velocities, dtype=np.float64)
            self._link_uw = link_wall_velocity(v, triangles, cuts.triangle, cuts.axis, cuts.sign)
        self._link_nodes = cuts.node + 1
        self._link_dirs = cuts.direction.astype(np.int64)
        self._link_inside = cuts.inside.copy()
        self._link_work = np.zeros(len(cuts))
        if self._membrane.name == "gradient":
            sgn = np.where(cuts.inside, 1.0, -1.0)
            cfix = np.full(len(cuts), np.nan)
            if self.reservoir is not None:
                cfix[cuts.inside] = self.reservoir
            d_x = np.where(cuts.inside, self.d_in, self.d_out)
            self._membrane_args = (self.flags, self._link_nodes, self._link_dirs,
                                   np.ascontiguousarray(cuts.b, dtype=np.float64),
                                   np.ascontiguousarray(cuts.normal * sgn[:, None]),
                                   np.ascontiguousarray(perm[cuts.triangle]), d_x, cfix,
                                   self._link_uw, self._link_inside, self._link_work)
        else:
            self._membrane_args = (self._link_nodes, self._link_dirs, self._link_coef,
                                   self._link_uw, self._link_inside, self._link_work)
        self._update_fd_mask(old_cuts if had_membrane else None)
        if had_membrane and len(flipped):
            refill_flipped(self._src, flipped, changed, flags, self.u[0], self.u[1], self.u[2],
                           self.refill == "linear")
        if had_membrane:
            changed[box] = False
        if self.reservoir is not None:
            self._clamp()

    def set_window(self, lo, hi, value: float) -> None:
        """Compute the solute only on the box ``lo <= (i, j, k) < hi`` (interior indices) and
        hold the rest at the equilibrium of concentration ``value`` (:mod:`transport_lbm.window`:
        the inflow concentration of a channel that starts at it). ``lo = None`` computes the
        whole box again (from the state as it is).

        The first call copies the state into the second buffer (the outside is then the same
        in both); a call with another box sets the nodes that enter or leave it to the
        equilibrium at ``value`` with the current velocity, in both buffers; every call resets
        the window's Dirichlet layer (its faces that are not faces of the domain).
        """
        w = self.walls
        if lo is None:
            self.window, self._shell = None, None
            self._runs = (w.run_ptr, w.run_lo, w.run_hi)
            return
        lo = np.asarray(lo, dtype=np.int64)
        hi = np.asarray(hi, dtype=np.int64)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo < 0) or np.any(hi > self.shape) \
                or np.any(hi - lo < 3):
            raise CaseError(f"transport.window: box {lo.tolist()}..{hi.tolist()} is not a box of "
                            f"at least 3 nodes per axis inside the lattice {self.shape}")
        value = float(value)
        u = self.u
        if self.window is None:
            for a, b in zip(self._src, self._dst):
                b[...] = a
        else:
            old = self.window
            if np.array_equal(old[0], lo) and np.array_equal(old[1], hi) and old[2] == value:
                return
            moved = box_difference((old[0], old[1]), (lo, hi), self.solid)
            set_equilibrium_at(*self._src, *moved, value, u[0], u[1], u[2])
            set_equilibrium_at(*self._dst, *moved, value, u[0], u[1], u[2])
        self.window = (lo, hi, value)
        self._runs = clip_runs(w.run_ptr, w.run_lo, w.run_hi, self.shape, lo, hi)
        self._shell = shell_nodes(self.shape, lo, hi, self.solid)
        set_equilibrium_at(*self._src, *self._shell, value, u[0], u[1], u[2])

    @property
    def window_nodes(self) -> int:
        """Fluid nodes the step computes (the window's, or every fluid node)."""
        return int(np.sum(self._runs[2] - np.maximum(self._runs[1], 1)))

    # ------------------------------------------------------------------ stepping
    def _clamp(self) -> None:
        if self._keep is None or self._keep_of is not self.flags:
            # the solid nodes stay empty; recomputed only when the flags were replaced
            self._keep = self.flags if self.solid is None else self.flags | self.solid
            self._keep_of = self.flags
        fields.clamp_outside(self._src, self._keep, self.reservoir, self.u[0], self.u[1],
                             self.u[2])

    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps.

        Raises
        ------
        InstabilityError
            When a population becomes non-finite or ``|c|`` passes ``BOUND_FACTOR`` times the
            largest initial or boundary concentration (:meth:`_set_bound`): checked whenever
            the step count is a multiple
            of ``check_interval`` (counted across calls, so a loop of ``step(1)`` calls pays one
            check per ``check_interval`` steps, not one per call: measured 27 % of a BGK step on
            200x80x80 with the former per-call full check), and with ``check_interval <= 0`` at
            the end of every call. :meth:`check_finite` checks on demand.
        """
        with numba_threads(self.threads):
            self._step(int(n))
        if self.check_interval <= 0:
            self._check_finite("concentration")

    def check_finite(self) -> None:
        """Raise InstabilityError if any population is non-finite or the concentration passed
        its bound (full check of all planes)."""
        self._check_finite("concentration", full=True)

    def _step(self, n: int) -> None:
        kern = self.scheme.kernel
        u0, u1, u2 = self.u[0], self.u[1], self.u[2]
        w = self.walls
        runs = self._runs
        for s in range(n):
            src, dst = self._src, self._dst
            if w.nlinks:
                # before the halo: a periodic copy then carries the bounce-back values
                bounce_back(src, dst, w.solid_node, w.fluid_node, w.direction)
            fill_halo(src, self._kinds, self._values)
            if self._link_dirs.shape[0]:
                self._last_inflow = self._membrane.kernel(src, *self._membrane_args)
            if self.scheme.needs_density:
                kern(*src, *dst, u0, u1, u2, self.tau, self._fd_mask, self.beta, self._periodic,
                     self._ring, *runs)
            else:
                kern(*src, *dst, u0, u1, u2, self.tau, *runs)
            self._src, self._dst = dst, src
            self.step_count += 1
            if self._shell is not None:
                set_equilibrium_at(*dst, *self._shell, self.window[2], u0, u1, u2)
            if self.reservoir is not None:
                self._clamp()
            if self.check_interval > 0 and self.step_count % self.check_interval == 0:
                self._check_finite("concentration")

    def _check_finite(self, what: str, full: bool = False) -> None:
        """Raise InstabilityError on a non-finite population or ``|c|`` above the bound
        (:meth:`_set_bound`). The default probe is ``4 max |g*_0|`` of the rest plane, in
        parallel (1/7 of the data; a non-finite or growing population anywhere reaches it
        within one step, see :func:`transport_lbm.fields.rest_plane_absmax`); ``full`` looks at
        every population and at ``c`` itself."""
        if full:
            ok = np.isfinite(fields.total(*self._src))
            ok = ok and not float(np.max(np.abs(self.concentration()))) > self._bound
        else:
            probe = 4.0 * fields.rest_plane_absmax(self._src[0], self._probe)
            ok = probe <= self._bound
        if ok:
            return
        i, j, k = fields.first_nonfinite(self._src)
        if i >= 0:
            g = [float(self._src[p][i + 1, j + 1, k + 1]) for p in range(7)]
            p = next(p for p in range(7) if not np.isfinite(g[p]))
            detail = f"non-finite population g_{p} = {g[p]}"
        else:
            c = np.abs(self.concentration())
            i, j, k = (int(v) for v in np.unravel_index(np.argmax(c), c.shape))
            if not c[i, j, k] > self._bound:
                return  # the rest plane's overshoot, with every c within the bound
            detail = (f"c = {self.concentration()[i, j, k]:.3g}, |c| above {self._bound:.3g} = "
                      f"{self.BOUND_FACTOR:g} x the largest initial or boundary concentration")
        raise InstabilityError(f"transport {what}", self.step_count,
                               f"lattice node ({i}, {j}, {k})", detail)

    # ------------------------------------------------------------------ diagnostics
    def concentration(self, out=None) -> np.ndarray:
        """Concentration field ``c = sum_i g_i``, shape (nx, ny, nz), float64."""
        if out is None:
            out = np.empty(self.shape, dtype=np.float64)
        fields.concentration_into(*self._src, out)
        return out

    def total_solute(self) -> float:
        """Total solute in the lattice, ``sum_x c(x)`` (float64 accumulation)."""
        return float(fields.total(*self._src))

    def solute_inside(self) -> float:
        """Total solute at the nodes inside the membrane."""
        return float(fields.masked_sum(*self._src, self.flags)[0])

    def mean_inside(self) -> float:
        """Volume-averaged concentration inside the membrane, ``c-bar`` (NaN without inside nodes)."""
        s, n = fields.masked_sum(*self._src, self.flags)
        return float(s / n) if n else float("nan")

    def solute_in_solid_max(self, full: bool = True) -> float:
        """Most solute at a solid node, ``max sum_i |g*_i|`` (0 without solid nodes; the scheme
        keeps it exactly 0).

        Parameters
        ----------
        full : bool
            Every solid node (a pass over the lattice); False: only the solid nodes next to
            the fluid, the only ones a step writes (the bounce-back slots), cheap enough for
            every step.
        """
        if self.solid is None:
            return 0.0
        if not full:
            return float(nodes_abs_max(*self._src, self.walls.wall_solid))
        return float(solid_abs_max(*self._src, self.solid))

    def membrane_flux(self) -> float:
        """Solute moved from the outside to the inside by the membrane flux in the last step."""
        return float(self._last_inflow)

    # ------------------------------------------------------------------ restart
    def state_arrays(self) -> dict:
        """Every array needed for a bitwise-identical restart (copies)."""
        arrays = {f"g{p}": self._src[p][1:-1, 1:-1, 1:-1].copy() for p in range(7)}
        arrays["step"] = np.array(self.step_count, dtype=np.int64)
        return arrays

    def load_state(self, arrays: dict) -> None:
        """Restore a state written by :meth:`state_arrays` (velocity and membrane are set
        separately, before or after)."""
        for p in range(7):
            a = np.asarray(arrays[f"g{p}"])
            if a.shape != self.shape:
                raise CaseError(f"state.g{p}: expected shape {self.shape}, got {a.shape}")
            self._src[p][1:-1, 1:-1, 1:-1] = a
        self.step_count = int(arrays["step"])
        # the maximum principle holds from any state on: bound from the restored one
        self._set_bound(float(np.max(np.abs(self.concentration()))))

    def checkpoint_arrays(self) -> dict:
        """Every array a bitwise restart of a run whose membrane moves each step needs
        (copies): the populations with their halos (``g0`` .. ``g6``), the step and
        velocity-check counters, the last membrane flux and, once a membrane is placed,
        what the next :meth:`set_membrane` starts from: the positions of the last one,
        the inside flags, the relaxation times and the finite-difference mask (all
        updated incrementally from one placement to the next)."""
        arrays = {f"g{p}": self._src[p].copy() for p in range(7)}
        arrays["counters"] = np.array([self.step_count, self._velocity_calls], dtype=np.int64)
        arrays["last_inflow"] = np.array(self._last_inflow, dtype=np.float64)
        if self.positions is not None:
            arrays.update(positions=self.positions.copy(), flags=self.flags.copy(),
                          tau=self.tau.copy(), fd_mask=self._fd_mask.copy())
        if self.window is not None:
            arrays["window"] = np.array([*self.window[0], *self.window[1], self.window[2]],
                                        dtype=np.float64)
        return arrays

    def load_checkpoint_arrays(self, arrays: dict, triangles=None) -> None:
        """Restore :meth:`checkpoint_arrays` output (same set-up; ``triangles``: the
        membrane's, when one was placed).

        The cut links of the saved positions are recomputed (bitwise those of the last
        placement: the next :meth:`set_membrane` resets their finite-difference mask
        entries); the link coefficients are not restored, so call :meth:`set_membrane`
        before the next step, as a coupled step does.
        """
        for p in range(7):
            a = np.asarray(arrays[f"g{p}"])
            if a.shape != self._src[p].shape:
                raise CaseError(f"state.g{p}: expected shape {self._src[p].shape}, got {a.shape}")
            self._src[p][...] = a
        self.step_count, self._velocity_calls = (int(v) for v in arrays["counters"])
        if "window" in arrays:
            # outside the window both buffers hold the same state: the copy restores the second
            w = np.asarray(arrays["window"])
            self.window = None
            self.set_window(w[:3].astype(np.int64), w[3:6].astype(np.int64), float(w[6]))
            for p in range(7):  # the saved Dirichlet layer, not one at the velocity set now
                self._src[p][...] = arrays[f"g{p}"]
        self._set_bound(float(np.max(np.abs(self.concentration()))))
        self._last_inflow = float(arrays["last_inflow"])
        if "positions" in arrays:
            if triangles is None:
                raise ValueError("load_checkpoint_arrays: the state has a membrane; give its "
                                 "triangles")
            self.positions = np.array(arrays["positions"], dtype=np.float64)
            self.triangles = np.asarray(triangles, dtype=np.int64)
            self.flags = np.array(arrays["flags"], dtype=np.bool_)
            self.cuts = mesh_lattice_geometry(self.positions, self.triangles, self.shape)[1]
            self.tau[...] = arrays["tau"]
            self._fd_mask[...] = arrays["fd_mask"]
            if not hasattr(self, "_changed"):
                self._changed = np.zeros(self.shape, dtype=np.bool_)
