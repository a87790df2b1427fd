"""Sparse fluid storage: only the fluid nodes are stored and updated (fluid runs with offsets).

:class:`SparseFlowSolver` provides :class:`flow_lbm.interface.FlowSolverInterface` (it is a
subclass of :class:`flow_lbm.solver.FlowSolver`; the box velocity and the opening faces are
read from the runs by the kernels of :mod:`flow_lbm.moments`, in the dense kernels'
arithmetic, and the collision's velocity for ``step(velocity_out=...)`` comes out of the
fused bulk kernel as in the dense storage) and the same physics (the
membrane's second magic parameter, ``force_magic``, included): the collision registry's generated kernels (:mod:`flow_lbm.sparse_kernels`,
rewritten line for line from the dense generator), Guo forcing, a relaxation time per node,
Bouzidi wall links and non-equilibrium-extrapolation inlets/outlets (the dense solver's own
fill kernels and index builders, :mod:`flow_lbm.boundaries`, with the indices mapped to
storage slots), so it reproduces the dense result to round-off (bitwise in practice).

Layout. The storage slots are the fluid nodes and ``H`` halo positions (every non-fluid
position a fluid node links to: solid nodes next to the fluid, positions beyond a
non-periodic face), in the padded lattice's C order. Halo slots are never collided; they hold
what the odd step pushes towards a wall and what the wall fill writes for the next odd step
to pull, exactly the roles the dense solver's solid nodes and ghost layer play. Periodic
neighbours are wrapped (no ghost copies). Because every neighbour of a fluid node is stored,
a run of consecutive fluid nodes along z sees each neighbour row as consecutive slots too: the
fluid nodes form ``R`` runs (``runs[r]`` = first slot, length, dense index of the first node;
split wherever an offset changes, e.g. at a periodic wrap) with one neighbour offset per
direction (``offsets[r, q]``: slot of ``x + c_q`` is ``n + offsets[r, q]``). The kernels loop
over runs (prange) and, inside a run, address all 19 populations directly with constant
offsets, so both AA steps vectorise like the dense kernel, and the index data is
``R x 19`` offsets (a few bytes per node) instead of a neighbour table per node. Per fluid
node: 19 populations plus the halo share, against 19 populations per *lattice* node in the
dense layout (the cross-slot is about a third fluid).

Field arguments stay dense lattice fields: ``force`` (3, nx, ny, nz) (what the immersed
boundary spreads into) and ``tau_field`` (nx, ny, nz), read at the node's dense index. State arrays are
in the sparse layout (a checkpoint restarts the sparse solver of the same scene).
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np

from runtime.numba_env import numba_threads

from .boundaries import padded_flat, prepare_links
from .collision import WALL_MAGIC, equilibrium
from .kernels import bouzidi_fill, bouzidi_fill_par, nee_fill, nee_fill_par
from .lattice import D3Q19
from .mass import plane_mass_sparse, plane_run_ptr, shift_sparse
from .moments import velocity_runs_sparse, zero_solid_box
from .solver import FlowSolver
from .sparse_kernels import sparse_bulk_kernel

__all__ = ["SparseFlowSolver", "fill_args"]

_L = D3Q19
_PLANE_INDEX = ("pb", "pf", "pff", "R", "Rff", "T")  # the padded index fields of PlaneArrays


def fill_args(kernel, solver, arrays):
    """Arguments after ``(F2, odd_next)`` of a boundary fill kernel, by parameter name: the
    lattice constants ``c, w, opp`` from ``solver`` (``_c``, ``_w``, ``_opp``), every other one
    from ``arrays`` (:class:`~flow_lbm.boundaries.LinkArrays` / ``PlaneArrays``), as
    :meth:`FlowSolver._step` passes them."""
    names = list(inspect.signature(kernel.py_func).parameters)[2:]
    return tuple(getattr(solver, "_" + n) if n in ("c", "w", "opp") else getattr(arrays, n) for n in names)


class SparseFlowSolver(FlowSolver):
    """D3Q19 flow solver storing only the fluid nodes.

    Parameters
    ----------
    Those of :class:`flow_lbm.solver.FlowSolver` (same meaning, same defaults).

    Attributes
    ----------
    n_fluid : int
        Stored and updated nodes ``N``.
    n_halo : int
        Halo slots ``H`` (wall and beyond-face positions next to the fluid).
    lin : ndarray int64 (N,)
        Flat dense index of each fluid node (C order).
    fluid_slots : ndarray int64 (N,)
        Storage slot of each fluid node.
    runs : ndarray uint64 (R, 3)
        Runs of fluid slots: first slot, length, dense index of the first node.
    offsets : ndarray uint64 (R, 19)
        Slot of ``x + c_q`` minus slot of ``x`` within each run (two's complement when
        negative: ``offsets.view(np.int64)`` gives the signed values).
    bytes_per_node : int
        Storage per fluid node (populations with the halo share, runs, offsets, index maps).
    """

    storage = "sparse"

    def __init__(self, shape, tau, collision="bgk", magic=WALL_MAGIC, dtype=np.float64, solid=None,
                 boundary_links=None, periodic=(True, True, True), inlets=(), outlets=(),
                 body_force=(0.0, 0.0, 0.0), force_field=False, tau_field=None, threads=None,
                 force_magic=None, wall_scheme="cli"):
        self._set_parameters(shape, tau, collision, magic, dtype, solid, periodic, threads)
        self._set_force_magic(force_magic, force_field)
        self.body_force = np.asarray(body_force, dtype=float).reshape(3)
        self._pshape = tuple(n + 2 for n in self.shape)
        self._dummy1 = np.zeros(1, dtype=self.dtype)
        self.force = np.zeros((3,) + self.shape, dtype=self.dtype) if force_field else None
        self._tau_field = None
        self._field_box = None
        if tau_field is not None:
            self.set_tau(tau_field)
        if self.force_magic is not None:
            self._check_fieldlam()

        # boundaries, in the dense solver's padded indices first (same builders, same checks)
        pbc = self._set_boundaries(inlets, outlets, boundary_links)
        dense_links = prepare_links(self.links, self.shape, self.periodic, self.solid, self.dtype,
                                    scheme=wall_scheme)
        self._check_open_faces()
        self._opp = _L.opposite.copy()
        self._c = _L.c.copy()
        self._w = _L.w.copy()

        self._build_nodes()
        self._links = self._map_fields(dense_links, lambda name, v: name != "dirs" and v.ndim == 1)
        self._planes_bc = self._map_fields(pbc, lambda name, v: name in _PLANE_INDEX)
        self._init_magic_region()
        self.initialize()

    def _check_fieldlam(self):
        """Refuse ``force_magic`` while the sparse kernels have no ``"fieldlam"`` variant."""
        tmode = "field" if self._tau_field is not None else "scalar"
        try:
            sparse_bulk_kernel("even", "trt", "fieldlam", tmode, self._dt)
        except (KeyError, ImportError) as exc:
            raise ValueError("force_magic: the sparse storage has no 'fieldlam' bulk kernel "
                             f"(flow_lbm.sparse_kernels: {exc}); use the dense storage") from None

    # ------------------------------------------------------------------ set-up
    def _build_nodes(self):
        """Storage slots, runs with their neighbour offsets, and the population buffer."""
        shape = np.array(self.shape)
        lin = np.flatnonzero(~self.solid.reshape(-1)).astype(np.int64)
        N = len(lin)
        if N == 0:
            raise ValueError("solid: no fluid node")
        x = np.stack(np.unravel_index(lin, self.shape), -1).astype(np.int64)
        fkeys = padded_flat(x, self.shape)
        nbkeys = np.empty((_L.q, N), np.int64)
        is_fluid = np.empty((_L.q, N), bool)
        for q in range(_L.q):
            y = x + _L.c[q]
            for a in range(3):
                if self.periodic[a]:
                    y[:, a] %= shape[a]
            inside = ((y >= 0) & (y < shape)).all(axis=1)
            fl = inside.copy()
            fl[inside] = ~self.solid[tuple(y[inside].T)]
            is_fluid[q] = fl
            nbkeys[q] = padded_flat(y, self.shape)
        halo = np.unique(nbkeys[~is_fluid])
        # slots in padded C order, fluid and halo interleaved: a z-run of fluid nodes then sees
        # every neighbour row as consecutive slots too (all of them are stored)
        self._keys_sorted = np.union1d(fkeys, halo)
        self._slot_of_sorted = np.arange(len(self._keys_sorted), dtype=np.int64)
        self.n_fluid, self.n_halo = N, len(halo)
        total = len(self._keys_sorted)
        if total >= 2 ** 31:  # pragma: no cover - far beyond one machine
            raise ValueError("sparse storage: more than 2^31 slots")
        slot = self._slot(fkeys)
        nb = self._slot(nbkeys)
        # runs: consecutive fluid slots, consecutive dense indices, one offset per direction
        brk = (np.diff(slot) != 1) | (np.diff(lin) != 1) | (np.diff(nb, axis=1) != 1).any(axis=0)
        starts = np.concatenate([[0], 1 + np.flatnonzero(brk)])
        lengths = np.diff(np.concatenate([starts, [N]]))
        # unsigned, so numba indexes without its negative-index wraparound test (which kept the
        # inner loop from vectorising); a negative offset is its two's complement, n + o wraps
        # to the right slot
        self.runs = np.ascontiguousarray(np.stack([slot[starts], lengths, lin[starts]], 1).astype(np.uint64))
        self.offsets = np.ascontiguousarray((nb[:, starts] - slot[starts]).T.astype(np.int64)).view(np.uint64)
        self.fluid_slots = slot
        self.lin = lin
        # the node of each run's first slot (box velocity); a run never leaves its z row
        self._runpos = np.ascontiguousarray(np.stack(np.unravel_index(lin[starts], self.shape), 1).astype(np.int64))
        if np.any(self._runpos[:, 2] + lengths > self.shape[2]):  # pragma: no cover - by construction
            raise RuntimeError("sparse storage: a run crosses a z row")
        isz = self.dtype.itemsize
        stride = -(-total * isz // 4096) * 4096 // isz + 64 // isz  # see flow_lbm.solver
        raw = np.zeros(_L.q * stride + 64 // isz, dtype=self.dtype)
        off = (-raw.ctypes.data % 64) // isz
        self._buf = raw[off:off + _L.q * stride]
        self._F2 = self._buf.reshape(_L.q, stride)
        self._rows = tuple(self._F2[q] for q in range(_L.q))
        self.lattice_updates_per_step = N
        self.bytes_per_node = int(round((_L.q * stride * isz + self.runs.nbytes + self.offsets.nbytes
                                         + lin.nbytes + slot.nbytes) / N))

    def neighbour_slots(self, q):
        """Slot of ``x_n + c_q`` for every fluid node n (N,) (from the runs' offsets)."""
        return self.fluid_slots + np.repeat(self.offsets[:, q].view(np.int64), self.runs[:, 1].astype(np.int64))

    def _slot(self, keys):
        """Storage slot of padded flat indices ``keys`` (any shape); every key must be stored."""
        keys = np.asarray(keys, dtype=np.int64)
        pos = np.searchsorted(self._keys_sorted, keys)
        pos = np.minimum(pos, len(self._keys_sorted) - 1)
        if keys.size and not np.array_equal(self._keys_sorted[pos], keys):
            raise ValueError("sparse storage: a boundary stencil reaches a position that is neither "
                             "fluid nor next to the fluid")
        return self._slot_of_sorted[pos]

    def _map_fields(self, arrays, is_index):
        """A copy of a :mod:`flow_lbm.boundaries` array set with its padded index fields
        (``is_index(name, value)``, integer arrays) mapped to storage slots."""
        out = {}
        for f in dataclasses.fields(arrays):
            v = getattr(arrays, f.name)
            if isinstance(v, np.ndarray) and v.dtype.kind in "iu" and is_index(f.name, v):
                v = np.ascontiguousarray(self._slot(v))
            out[f.name] = v
        return type(arrays)(**out)

    def _pop_index(self, nodes):
        """Storage slot of the lattice positions ``nodes`` (m, 3), unpadded, possibly one step
        beyond a face (periodic axes wrapped, as the storage holds no ghost copies)."""
        x = np.array(nodes, dtype=np.int64)
        for a in range(3):
            if self.periodic[a]:
                x[:, a] %= self.shape[a]
        return self._slot(padded_flat(x, self.shape))

    def _parity_cols(self):
        """(slot of f_i, column of :attr:`offsets` towards where it lives or -1) at this parity:
        even slot i at x, odd slot ibar at x - c_i = x + c_ibar."""
        if self.time_step % 2 == 0:
            return np.arange(_L.q, dtype=np.int64), np.full(_L.q, -1, dtype=np.int64)
        opp = _L.opposite.astype(np.int64)
        return opp, opp

    # ------------------------------------------------------------------ fields for a partner
    def velocity_box(self, out, box=None):
        """:meth:`FlowSolver.velocity_box` over the fluid runs
        (:func:`flow_lbm.moments.velocity_runs_sparse`: the dense kernel's arithmetic, so the
        same bits); solid nodes of the box get 0."""
        plane, col = self._parity_cols()
        f = self._force_arrays().reshape(3, -1)
        b = self.body_force
        whole = box is None
        if whole:
            box = tuple((0, n) for n in self.shape)
        lims = (box[0][0], box[0][1], box[1][0], box[1][1], box[2][0], box[2][1])
        zero_solid_box(self._mask, *lims, out)
        velocity_runs_sparse(*(self._rows[q] for q in plane), self.runs, self.offsets, col, self._runpos,
                             f[0], f[1], f[2], float(b[0]), float(b[1]), float(b[2]), *lims, out)
        if whole or any(lo == 0 or hi == n for (lo, hi), n in zip(box, self.shape)):
            self.face_velocity(out)
        return out

    def _velocity_args(self, out, zero_solid=True):
        """The velocity-output arguments of the bulk kernels for ``out`` (3, nx, ny, nz): its
        flat components, after setting its solid nodes (which no kernel visits) to 0 when
        ``zero_solid`` (a pass over the whole lattice: at 80 across a third of the flow's
        step on one thread, hence the caller's promise ``zero_solid=False``)."""
        if zero_solid:
            zero_solid_box(self._mask, 0, self.shape[0], 0, self.shape[1], 0, self.shape[2],
                           out)
        flat = out.reshape(3, -1)
        return flat[0], flat[1], flat[2]

    # ------------------------------------------------------------------ mass levelling
    def _mass_args(self):
        """The run tables of :func:`flow_lbm.mass.plane_mass_sparse` (built once)."""
        if getattr(self, "_mass_tables", None) is None:
            self._mass_tables = (self.runs.view(np.int64), self.offsets.view(np.int64),
                                 plane_run_ptr(self._runpos, self.shape[0]),
                                 np.ascontiguousarray(self._report_mask.reshape(-1)),
                                 np.ascontiguousarray(_L.opposite, dtype=np.int64))
        runs, offs, ptr, mask, opp = self._mass_tables
        return runs, offs, ptr, mask, bool(self.time_step % 2), opp

    def _plane_mass(self):
        """``P[q, i]`` of :mod:`flow_lbm.mass` from the runs (the dense order, so the same
        bits as the dense storage), without dense copies of the populations."""
        P = np.zeros((_L.q, self.shape[0]))
        plane_mass_sparse(self._F2, *self._mass_args(), P)
        return P

    def _shift_runs(self, add):
        """``f_q += add[q]`` at the interior fluid nodes (:meth:`FlowSolver._shift_density`)."""
        shift_sparse(self._F2, *self._mass_args(), add)

    # ------------------------------------------------------------------ state
    def _views(self):
        """The pre-collision populations f_i(x, t) as 19 dense (nx, ny, nz) arrays (0 at solid
        nodes): slot i at x (even time_step) or slot ibar at x - c_i (odd)."""
        out = []
        for q in range(_L.q):
            v = np.zeros(self.shape, self.dtype)
            if self.time_step % 2 == 0:
                vals = self._F2[q, self.fluid_slots]
            else:
                qb = _L.opposite[q]
                vals = self._F2[qb, self.neighbour_slots(qb)]
            v.reshape(-1)[self.lin] = vals
            out.append(v)
        return out

    def initialize(self, density=1.0, velocity=None):
        """Set the populations to f^eq(rho, u - F/(2 rho)) (see :meth:`FlowSolver.initialize`);
        ``density`` / ``velocity`` scalar or dense fields. Only at an even time step."""
        if self.time_step % 2:
            raise RuntimeError("initialize: only at an even time step")
        lin = self.lin
        rho = np.broadcast_to(np.asarray(density, dtype=float), self.shape).reshape(-1)[lin]
        if velocity is None:
            u = np.zeros((3, len(lin)))
        else:
            u = np.broadcast_to(np.asarray(velocity, float), (3,) + self.shape).reshape(3, -1)[:, lin]
        u = u - 0.5 * self._total_force().reshape(3, -1)[:, lin] / rho
        feq = equilibrium(rho, u)
        self._F2[...] = _L.w[:, None]
        self._F2[:, self.fluid_slots] = feq

    # ------------------------------------------------------------------ stepping
    def _modes(self, plain=False):
        """``(force mode, tau mode)`` of the bulk kernel: the solver's own, or with ``plain``
        those of the kernel without the force field, the relaxation-time field and the magic
        region (force ``"none"``, or ``"uniform"`` with a body force; tau ``"scalar"``)."""
        if not plain and self.force is not None:
            fmode = "field" if self.force_magic is None else "fieldlam"
        elif np.any(self.body_force != 0):
            fmode = "uniform"
        else:
            fmode = "none"
        tmode = "field" if self._tau_field is not None and not plain else "scalar"
        return fmode, tmode

    def _bulk_args(self, plain=False, r0=0, r1=None):
        """``(key, args)`` of the bulk kernel of :meth:`_modes` over the runs ``[r0, r1)``
        (default all); ``plain`` for the runs :meth:`set_field_box` leaves outside."""
        fmode, tmode = self._modes(plain)
        wa, wb = self.model.rates(self.tau, self.magic)
        if fmode in ("field", "fieldlam"):
            f = self.force.reshape(3, -1)
            fx, fy, fz = f[0], f[1], f[2]
        else:
            fx = fy = fz = self._dummy1
        tf = self._tau_field.reshape(-1) if tmode == "field" else self._dummy1
        s = self._scal
        r1 = len(self.runs) if r1 is None else r1
        args = (*self._rows, self.runs[r0:r1], self.offsets[r0:r1], fx, fy, fz, tf, r1 - r0, s(wa), s(wb),
                s(self.magic), s(self.body_force[0]), s(self.body_force[1]), s(self.body_force[2]))
        if fmode == "fieldlam":
            args += (s(self.model.rates(self.tau, self.force_magic)[1]), s(self.force_magic),
                     self.magic_region.reshape(-1))
        return (self.model.kernel_key, fmode, tmode), args

    def _field_runs(self):
        """``(r0, r1)``: the runs that need the field kernel, all without a field box
        (:meth:`set_field_box`); otherwise those whose x lies in the box's x range grown to
        the magic region's box, the others taking the plain kernel (:meth:`_modes`). With a
        zero force, ``tau_field == tau`` and ``magic_region`` 0 the field kernel computes
        ``F + 0``, ``x - 0`` and ``1/tau`` where the plain one takes ``F``, ``x`` and the rates
        of the scalar tau: the same bits (tests/flow/test_sparse.py), at the plain kernel's
        cost (no force, tau or region reads, no divisions by tau)."""
        box = self._field_box
        if box is None:
            return 0, len(self.runs)
        spans = [box[0]]
        if self.force_magic is not None and self._magic_box is not None:
            spans.append(self._magic_box[0])
        spans = [(lo, hi) for lo, hi in spans if hi > lo]
        if not spans:
            return 0, 0
        lo, hi = min(a for a, _ in spans), max(b for _, b in spans)
        x = self._runpos[:, 0]  # runs are in slot (C) order: x non-decreasing
        return int(np.searchsorted(x, lo, "left")), int(np.searchsorted(x, hi, "left"))

    def _segments(self):
        """``[(key, args), ...]``: the bulk-kernel calls of one step, over disjoint run ranges
        (the AA pattern updates every node from its own slots only, so in any order)."""
        r0, r1 = self._field_runs()
        R = len(self.runs)
        if (r0, r1) == (0, R) or self._modes(plain=True) == self._modes():
            return [self._bulk_args()]
        segs = [self._bulk_args(plain=True, r0=0, r1=r0)] if r0 > 0 else []
        if r1 > r0:
            segs.append(self._bulk_args(r0=r0, r1=r1))
        if r1 < R:
            segs.append(self._bulk_args(plain=True, r0=r1))
        return segs

    def _bulk_kernels(self, key, velocity=False):
        """(even, odd) sparse bulk kernels for ``key`` of :meth:`_bulk_args`, with the velocity
        output (:meth:`_velocity_args`) when ``velocity``."""
        return (sparse_bulk_kernel("even", *key, self._dt, velocity=velocity),
                sparse_bulk_kernel("odd", *key, self._dt, velocity=velocity))

    def step(self, n=1, velocity_out=None, zero_solid=True):
        """Advance ``n`` time steps; ``velocity_out`` as :meth:`FlowSolver.step` (written by the
        last step's fused kernel, the dense kernel's arithmetic: the same bits); with
        ``zero_solid=False`` its solid nodes are left as they are
        (:meth:`flow_lbm.interface.FlowSolverInterface.step`)."""
        threads = self.threads
        if threads is None and self.n_fluid < self.SMALL:
            threads = 1
        n = int(n)
        if velocity_out is not None:
            velocity_out = self._check_velocity_out(velocity_out)
        with numba_threads(threads):
            self._step(n, velocity_out, zero_solid)

    def _step(self, n, velocity_out=None, zero_solid=True):
        if n < 1:
            return
        calls = []
        uflat = None if velocity_out is None else self._velocity_args(velocity_out, zero_solid)
        for key, args in self._segments():
            even, odd = self._bulk_kernels(key)
            if uflat is not None:
                even_u, odd_u = self._bulk_kernels(key, velocity=True)
                uargs = args + uflat
            else:
                even_u = odd_u = uargs = None
            calls.append((even, odd, even_u, odd_u, args, uargs))
        la, pb = self._links, self._planes_bc
        has_links, has_planes = len(la.dirs) > 0, len(pb.pb) > 0
        bz = bouzidi_fill_par if len(la.dirs) > self.PARALLEL_FILL else bouzidi_fill
        ne = nee_fill_par if len(pb.pb) > self.PARALLEL_FILL // 4 else nee_fill
        bza = fill_args(bz, self, la)
        nea = fill_args(ne, self, pb)
        F2 = self._F2
        for it in range(n):
            last = velocity_out is not None and it == n - 1
            if self.time_step % 2 == 0:
                for even, _, even_u, _, args, uargs in calls:
                    if last:
                        even_u(*uargs)
                    else:
                        even(*args)
                if has_planes:
                    ne(F2, True, *nea)
                if has_links:
                    bz(F2, True, *bza)
            else:
                for _, odd, _, odd_u, args, uargs in calls:
                    if last:
                        odd_u(*uargs)
                    else:
                        odd(*args)
                if has_planes:
                    ne(F2, False, *nea)
                if has_links:
                    bz(F2, False, *bza)
            self.time_step += 1

