"""MPI domain decomposition of the D3Q19 flow solver: slabs along x with halo exchange.

``mpiexec -n K python -m mpi4py -m flow_lbm CASE.toml`` runs a scene on K ranks; each rank
owns the x-planes ``x0 <= x < x1`` of the global lattice (:func:`slab_bounds`, as even as
possible) in a :class:`flow_lbm.solver.FlowSolver` of shape ``(x1 - x0, ny, nz)`` whose
x-ghost layers are filled by messages instead of the periodic copies. Results equal the
one-rank run to round-off (in practice bitwise: the same kernels do the same arithmetic on
the same values).

Halo exchange and the AA pattern (Bailey et al. 2009; the layout of :mod:`flow_lbm.solver`):

* after the **even** step (slot ibar at x holds f*_i(x), the population moving along c_i)
  the odd step at a slab's first and last plane pulls from the neighbours' planes: each rank
  sends the 5 slots with c_x = +1 (populations moving down) of its first interior plane down
  and the 5 slots with c_x = -1 of its last interior plane up, into the receiver's ghost
  plane (the MPI version of ``ghost_fill`` along x);
* after the **odd** step (f*_i(x) pushed to slot i at x + c_i) what a rank pushed into its
  ghost planes belongs to the neighbour: the 5 slots with c_x = -1 of the low ghost go down,
  the 5 slots with c_x = +1 of the high ghost go up, into the receiver's last/first interior
  plane (the MPI version of ``ghost_fold``).

So every rank sends two messages per time step, each ``5 (ny + 2) (nz + 2)`` values, posted
together (Irecv/Isend, Waitall). The boundary fills are ordered around the exchange so that
each reads and writes what the one-rank run would:

* even: inlets/outlets (non-equilibrium extrapolation) run before the exchange (their
  targets on a slab's first/last plane are sent); the wall links (Bouzidi) after it: they may
  read the neighbour's populations from a ghost plane, and their targets are read by this
  rank's own odd step only (a target in a ghost plane stays there);
* odd: inlets/outlets run before the exchange (their targets in a ghost plane travel with the
  fold), the wall links after it (they read what the neighbour pushed in).

By default the messages are in flight while the slab's interior planes update (``overlap``):
planes 1 and n and their inlet/outlet nodes first, post the messages, then planes 2 .. n-1
(the bulk kernel run on plane views), then wait. Any node order is valid inside an AA step,
so the result is the same bit for bit.

Along a periodic x the first and last ranks are neighbours (one rank: itself). y and z keep the
solver's own periodic ghost handling (which runs over the full padded x extent, so edge and
corner ghosts come out right in either order). Not supported: z periodic together with wall
links or inlets/outlets (the solver's z touch-up entries are not translated to slabs).

Storage: each slab is dense (:class:`SlabSolver`) or sparse (:class:`SparseSlabSolver`,
``storage="sparse"``: the positions beyond its x faces that its fluid links to are halo slots
and play the ghost planes' role). The sparse messages carry the positions the sender stores on
its sent plane and the receiver on its receiving plane, as index lists into the population
buffer built once at set-up from the keys the neighbours swap; the step is the dense one
without the y/z ghost copies (the sparse storage wraps periodic neighbours) and without the
overlap. Either gives the dense one-process result bit for bit
(tests/flow/test_storage_decomposition.py).

Fields (:meth:`DistributedFlowSolver.density`, ``velocity``, ``mass``) are assembled on every
rank (Allgatherv: every rank takes the same decisions in :func:`flow_lbm.scenes.run_scene`);
:meth:`DistributedFlowSolver.state_arrays` gathers the global state to rank 0 in exactly the
layout of :meth:`FlowSolver.state_arrays`, so a checkpoint written with any K (or by the
one-rank :class:`FlowSolver`) restarts with any other K; sparse slabs gather their buffers in
rank order (a restart needs the same K).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
import types

import numpy as np

from runtime.errors import CaseError, InstabilityError
from runtime.numba_env import numba_threads

from . import solver as _solver
from .boundaries import prepare_links
from .geometry import BoundaryLinks
from .interface import STORAGES
from .kernels import bouzidi_fill, bouzidi_fill_par, ghost_fill, ghost_fold, nee_fill, nee_fill_par
from .lattice import D3Q19
from .mass import ordered_total, plane_mass_table
from .solver import FlowSolver, boundary_setup
from .sparse import SparseFlowSolver
from .sparse import fill_args as _fill_args

__all__ = ["slab_bounds", "DistributedFlowSolver", "SlabSolver", "world", "launched_comm", "solver_class",
           "make_solver", "NullWriter", "is_root"]

_L = D3Q19
_DOWN, _UP = 11, 12
# mpi4py.MPI is imported inside the functions that need it: importing it initialises MPI, which a
# one-process run must not do (launched_comm).


def world():
    """``mpi4py.MPI.COMM_WORLD``, or None when mpi4py is not importable."""
    try:
        from mpi4py import MPI
    except ImportError:  # pragma: no cover - mpi4py is a dependency
        return None
    return MPI.COMM_WORLD


def launched_comm():
    """``COMM_WORLD`` when this process is one of several MPI ranks (started by mpiexec, or
    ``python -m mpi4py``), else None. Does not initialise MPI in a plain one-process run."""
    env = ("PMI_SIZE", "PMI_RANK", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_RANK")
    if "mpi4py.MPI" not in sys.modules and not any(k in os.environ for k in env):
        return None
    c = world()
    return c if c is not None and c.Get_size() > 1 else None


def is_root(solver) -> bool:
    """Whether this process writes the output of ``solver`` (rank 0, or not distributed)."""
    return getattr(solver, "rank", 0) == 0


class NullWriter:
    """Stands in for :class:`runtime.output.RunWriter` on ranks other than 0 (writes nothing)."""

    def write_lattice(self, *args, **kwargs):
        pass

    def write_mesh(self, *args, **kwargs):
        pass

    def diagnostics(self, *args, **kwargs):
        pass

    def flush(self):
        pass

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def slab_bounds(n: int, k: int) -> list[tuple[int, int]]:
    """Split ``n`` planes into ``k`` contiguous slabs ``(x0, x1)`` whose sizes differ by at
    most one (the first ``n % k`` slabs get the extra plane)."""
    if k < 1 or n < k:
        raise ValueError(f"slab_bounds: cannot split {n} planes over {k} ranks")
    base, extra = divmod(n, k)
    out, x0 = [], 0
    for r in range(k):
        x1 = x0 + base + (1 if r < extra else 0)
        out.append((x0, x1))
        x0 = x1
    return out


def global_stride(shape, dtype) -> int:
    """Plane stride of :class:`FlowSolver`'s population buffer for a lattice ``shape``
    (the padded plane rounded up to 4 KiB plus 64 bytes; see :mod:`flow_lbm.solver`)."""
    isz = np.dtype(dtype).itemsize
    P = (shape[0] + 2) * (shape[1] + 2) * (shape[2] + 2)
    return -(-P * isz // 4096) * 4096 // isz + 64 // isz


class _Slab:
    """What a slab adds to a storage: its global faces are checked by
    :class:`DistributedFlowSolver` on the global geometry, its boundary arrays are the global
    lattice's translated to the slab (x unwrapped: indices -1 and n are the ghost planes, so a
    link across the slab face reads/writes the ghost plane)."""

    def _check_open_faces(self):
        return None

    def set_links(self, la):
        """Use the (translated, padded) wall-link arrays ``la``, mapped to this storage."""
        self._links = la


class SlabSolver(_Slab, FlowSolver):
    """The dense :class:`FlowSolver` of one slab; its x ghost planes are filled by a halo
    exchange. Built by :class:`DistributedFlowSolver` (use that)."""


class SparseSlabSolver(_Slab, SparseFlowSolver):
    """The :class:`flow_lbm.sparse.SparseFlowSolver` of one slab: the positions beyond its x
    faces that its fluid links to are halo slots, filled by the halo exchange. Built by
    :class:`DistributedFlowSolver` (use that)."""

    def set_links(self, la):
        self._links = self._map_fields(la, lambda name, v: name != "dirs" and v.ndim == 1)


SLABS = {"dense": SlabSolver, "sparse": SparseSlabSolver}
"""The slab solver of each storage."""


class DistributedFlowSolver:
    """The flow solver decomposed into slabs along x over the ranks of ``comm``.

    Same parameters and public API as :class:`flow_lbm.solver.FlowSolver`, with global
    arrays (``solid``, ``tau_field``, inlet velocities, ``initialize``'s fields) on every
    rank; in addition

    Parameters
    ----------
    storage : str
        ``"dense"`` (default) or ``"sparse"``: the storage of every slab
        (:class:`SlabSolver` / :class:`SparseSlabSolver`).
    comm : mpi4py communicator, optional
        Default :func:`launched_comm`: ``COMM_WORLD`` when started on several ranks, else one
        rank without MPI. Every call that returns a field is collective.
    min_planes : int
        Refuse slabs thinner than this (the inlet extrapolation reads three planes inwards).
    overlap : bool
        Overlap the halo exchange with the update of the slab's interior planes (default):
        update planes 1 and n, fill their inlet/outlet nodes, start the messages, update
        planes 2 .. n-1 and the other inlet/outlet nodes, then wait. Same result either way
        (every node reads and writes only its own entries in an AA step, so the order of
        nodes is free). Dense storage only, not with y or z periodic.

    Attributes
    ----------
    rank, size : int
    bounds : (x0, x1) of this rank's slab.
    messages_per_step, bytes_per_message : int
        Messages this rank sends per time step (its neighbours) and their size (dense: the
        largest, sparse: the largest of its messages).
    exchange_seconds : float
        Wall time spent in the halo exchange so far (packing, waiting, unpacking).
    local : SlabSolver or SparseSlabSolver
        This rank's solver; ``local.force`` (3, x1 - x0, ny, nz) is this rank's part of the
        force field.
    solid : bool (nx, ny, nz), global.
    storage : str
        The slabs' storage. Dense: :meth:`state_arrays` is the one-rank dense layout (restarts
        with any number of ranks); sparse: the slabs' buffers one after the other (restarts
        with the same number of ranks).
    """

    MAGIC_MARGIN = FlowSolver.MAGIC_MARGIN
    MAGIC_WALL_LAYERS = FlowSolver.MAGIC_WALL_LAYERS

    def __init__(self, shape, tau, collision="bgk", magic=3 / 16, dtype=np.float64, solid=None,
                 boundary_links=None, periodic=(True, True, True), inlets=(), outlets=(),
                 body_force=(0.0, 0.0, 0.0), force_field=False, tau_field=None, threads=None,
                 force_magic=None, wall_scheme="cli", storage="dense", comm=None, min_planes=4,
                 overlap=True):
        if storage not in SLABS:
            raise ValueError(f"storage: 'dense' or 'sparse', got {storage!r}")
        self.storage = storage
        self.overlap = bool(overlap) and storage == "dense"
        self.comm = launched_comm() if comm is None else comm
        self.rank = 0 if self.comm is None else self.comm.Get_rank()
        self.size = 1 if self.comm is None else self.comm.Get_size()
        self.shape = tuple(int(n) for n in shape)
        nx, ny, nz = self.shape
        self.periodic = tuple(bool(p) for p in periodic)
        if (storage == "dense" and self.periodic[2]
                and (len(inlets) + len(outlets) or (boundary_links is not None and len(boundary_links)))):
            raise NotImplementedError("DistributedFlowSolver: z periodic with wall links or "
                                      "inlets/outlets is not supported (make x or y the periodic axis)")
        self.bounds_all = slab_bounds(nx, self.size)
        x0, x1 = self.bounds = self.bounds_all[self.rank]
        if min(b - a for a, b in self.bounds_all) < min_planes:
            raise ValueError(f"DistributedFlowSolver: {nx} planes over {self.size} ranks gives slabs "
                             f"thinner than {min_planes} planes")
        self.dtype = np.dtype(dtype)
        self.solid = np.zeros(self.shape, bool) if solid is None else np.asarray(solid, bool).copy()
        if self.solid.shape != self.shape:
            raise ValueError(f"solid: shape {self.solid.shape} != {self.shape}")
        self.tau = float(tau)
        self.collision = collision

        # global boundary arrays (O(surface)), then their slab part
        gplanes, plane_mask, links = boundary_setup(inlets, outlets, boundary_links, self.shape, self.periodic,
                                                    self.solid, self.dtype)
        glinks = prepare_links(links, self.shape, self.periodic, self.solid, self.dtype, scheme=wall_scheme)
        glob = types.SimpleNamespace(shape=self.shape, periodic=self.periodic, solid=self.solid,
                                     _plane_mask=plane_mask, links=links,
                                     MAGIC_WALL_LAYERS=self.MAGIC_WALL_LAYERS)
        FlowSolver._check_open_faces(glob)
        self._report_mask = ~self.solid & ~plane_mask
        pshape = tuple(n + 2 for n in self.shape)
        self._gmode = gplanes.mode
        self._gfaces = tuple(gplanes.nodes.T)
        self._ginner = tuple(np.array(np.unravel_index(gplanes.pf, pshape)) - 1)

        tf = None if tau_field is None else np.asarray(tau_field)[x0:x1]
        sel = (links.nodes[:, 0] >= x0) & (links.nodes[:, 0] < x1) if len(links) else np.zeros(0, bool)
        loc_links = BoundaryLinks(links.nodes[sel] - np.array([x0, 0, 0]), links.dirs[sel], links.q[sel])
        self.local = SLABS[storage]((x1 - x0, ny, nz), tau, collision=collision, magic=magic, dtype=dtype,
                                    solid=self.solid[x0:x1], boundary_links=loc_links,
                                    periodic=(False,) + self.periodic[1:], inlets=self._local_bcs(inlets),
                                    outlets=self._local_bcs(outlets), body_force=body_force,
                                    force_field=force_field, tau_field=tf, threads=threads,
                                    force_magic=force_magic, wall_scheme=wall_scheme)
        self.body_force = self.local.body_force
        self.force_magic = self.local.force_magic
        if self.force_magic is not None:
            # near-wall nodes of the whole lattice (a wall in the neighbour's slab counts)
            self._magic_ok = FlowSolver._force_magic_allowed(glob)
            self.local._init_magic_region(self._magic_ok[x0:x1].copy())
            self._magic_box = None
        # the slab solver sees x - c_i beyond its faces as outside the lattice: take the global
        # link arrays instead, translated to the slab (x unwrapped: ghost planes 0 and n + 1)
        la = self._translate_links(glinks, sel, links.nodes[sel, 0] - x0)
        n = x1 - x0
        self._check_slab(la.ps, "wall links")
        self._check_slab(la.pxm, "wall links")
        pb = self.local._planes_padded
        for name in ("pb", "pf", "pff", "R", "Rff", "T"):
            if hasattr(pb, name):
                self._check_slab(getattr(pb, name), "inlets/outlets", inner=name in ("pf", "pff"))
        self.local.set_links(la)
        self._gps = glinks.ps[sel]  # the one-rank layout's target of each local link (state gathering)
        P = self.local._pshape[1] * self.local._pshape[2]
        plane = la.ps // P
        self._ghost_target = (plane == 0) | (plane == n + 1)
        self._setup_exchange()
        self._sizes = None
        if storage == "sparse":
            self._slab_sizes()  # collective: here, where every rank is
        self.initialize()

    def _translate_links(self, gl, sel, ref):
        """The global :class:`~flow_lbm.boundaries.LinkArrays` rows ``sel`` in slab indices:
        padded flat index fields (int, one per link) and node coordinates ((L, 3) int) move
        to the slab, x taken as the image nearest to the link's node (local x ``ref``)."""
        nx = self.shape[0]
        x0 = self.bounds[0]
        P = (self.shape[1] + 2) * (self.shape[2] + 2)
        L = len(gl.dirs)

        def near(xl):
            cand = xl[None] + np.array([-nx, 0, nx]).reshape((3,) + (1,) * xl.ndim)
            k = np.argmin(np.abs(cand - ref.reshape(ref.shape + (1,) * (xl.ndim - 1))[None]), axis=0)
            return np.take_along_axis(cand, k[None], 0)[0]

        out = {}
        for f in dataclasses.fields(gl):
            v = getattr(gl, f.name)
            if not isinstance(v, np.ndarray) or v.shape[:1] != (L,):
                out[f.name] = v
                continue
            v = v[sel]
            if f.name != "dirs" and v.dtype.kind in "iu" and v.ndim == 1:
                xl = near(v // P - 1 - x0)
                v = (xl + 1) * P + v % P
            elif v.dtype.kind in "iu" and v.ndim == 2 and v.shape[1] == 3:
                v = v.copy()
                v[:, 0] = near(v[:, 0] - x0)
            out[f.name] = np.ascontiguousarray(v)
        return type(gl)(**out)

    def _local_bcs(self, items):
        """The inlets/outlets of the global faces that lie (partly) in this slab, restricted to it."""
        x0, x1 = self.bounds
        out = []
        for bc in items:
            if bc.axis == 0:
                if (bc.side == "low" and x0 == 0) or (bc.side == "high" and x1 == self.shape[0]):
                    out.append(bc)
                continue
            v = getattr(bc, "velocity", None)
            if v is not None and np.ndim(v) == 3:
                out.append(dataclasses.replace(bc, velocity=np.asarray(v)[:, x0:x1]))
            else:
                out.append(bc)
        return tuple(out)

    def _check_slab(self, flat, what, inner=False):
        """Refuse a slab so thin that a boundary stencil reaches past its ghost planes."""
        n = self.bounds[1] - self.bounds[0]
        P = self.local._pshape[1] * self.local._pshape[2]
        plane = np.asarray(flat) // P
        lo, hi = (1, n) if inner else (0, n + 1)
        if plane.size and (plane.min() < lo or plane.max() > hi):
            raise ValueError(f"DistributedFlowSolver: slab {self.bounds} is too thin for the {what}")

    # ------------------------------------------------------------------ set-up
    def _setup_exchange(self):
        r, k = self.rank, self.size
        per = self.periodic[0]
        lo = r - 1 if r > 0 else (k - 1 if per else None)
        hi = r + 1 if r < k - 1 else (0 if per else None)
        self._lo, self._hi = lo, hi
        cx = _L.c[:, 0]
        hi_slots = np.nonzero(cx == 1)[0].astype(np.int64)
        lo_slots = np.nonzero(cx == -1)[0].astype(np.int64)
        self._hi_slots, self._lo_slots = hi_slots, lo_slots
        _, nyp, nzp = self.local._pshape
        self._plane = nyp * nzp
        dt = self.dtype
        self.exchange_seconds = 0.0  # wall time spent packing, exchanging and unpacking
        self.messages_per_step = int(lo is not None) + int(hi is not None)
        if self.storage == "sparse":
            self._setup_sparse_exchange()
            return
        m = len(lo_slots)
        bufs = ([np.zeros((m, self._plane), dt), np.zeros((m, self._plane), dt)],  # to lo, to hi
                [np.zeros((m, self._plane), dt), np.zeros((m, self._plane), dt)])  # from lo, from hi
        self._bufs = {True: bufs, False: bufs}
        self.bytes_per_message = m * self._plane * dt.itemsize

    def _plane_keys(self, p):
        """(y, z) part of the padded keys this sparse slab stores on padded x-plane ``p``
        (sorted), and their slots."""
        loc = self.local
        keys = loc._keys_sorted
        sel = keys // self._plane == p
        return keys[sel] % self._plane, loc._slot_of_sorted[sel]

    def _setup_sparse_exchange(self):
        """Flat buffer indices of every message of a sparse slab: the positions of the sent
        plane that the receiver stores on its receiving plane (both sides compute the same
        sorted list from each other's stored keys, swapped once here)."""
        n = self.bounds[1] - self.bounds[0]
        mine = {p: self._plane_keys(p) for p in (0, 1, n, n + 1)}
        low = (mine[0][0], mine[1][0])  # what the lower neighbour needs of my planes 0, 1
        high = (mine[n + 1][0], mine[n][0])  # ... the upper one of my planes n + 1, n
        lo, hi = self._lo, self._hi
        if self.size == 1:
            from_lo = high if lo is not None else None  # periodic onto itself
            from_hi = low if hi is not None else None
        else:
            from mpi4py import MPI

            null = MPI.PROC_NULL
            from_hi = self.comm.sendrecv(low, dest=null if lo is None else lo, sendtag=_DOWN,
                                         source=null if hi is None else hi, recvtag=_DOWN)
            from_lo = self.comm.sendrecv(high, dest=null if hi is None else hi, sendtag=_UP,
                                         source=null if lo is None else lo, recvtag=_UP)
        stride = self.local._F2.shape[1]
        his, los = self._hi_slots, self._lo_slots

        def index(plane, keys, slots):
            yz, sl = mine[plane]
            common = np.intersect1d(yz, keys)
            pos = sl[np.searchsorted(yz, common)]
            return np.ascontiguousarray((slots[:, None] * stride + pos[None, :]).reshape(-1))

        empty = np.zeros(0, np.int64)
        plans = {}
        for even in (True, False):
            if even:  # planes 1 / n -> the neighbours' ghosts; their planes n / 1 -> my ghosts 0 / n + 1
                s_lo = index(1, from_lo[0], his) if lo is not None else empty
                s_hi = index(n, from_hi[0], los) if hi is not None else empty
                r_lo = index(0, from_lo[1], los) if lo is not None else empty
                r_hi = index(n + 1, from_hi[1], his) if hi is not None else empty
            else:  # ghosts 0 / n + 1 -> the neighbours' planes n / 1; theirs -> my planes 1 / n
                s_lo = index(0, from_lo[1], los) if lo is not None else empty
                s_hi = index(n + 1, from_hi[1], his) if hi is not None else empty
                r_lo = index(1, from_lo[0], his) if lo is not None else empty
                r_hi = index(n, from_hi[0], los) if hi is not None else empty
            plans[even] = (s_lo, s_hi, r_lo, r_hi)
        self._sparse_plan = plans
        dt = self.dtype
        self._bufs = {even: ([np.zeros(len(v), dt) for v in plans[even][:2]],
                             [np.zeros(len(v), dt) for v in plans[even][2:]]) for even in (True, False)}
        self.bytes_per_message = max([len(v) for pl in plans.values() for v in pl] + [0]) * dt.itemsize

    # ------------------------------------------------------------------ exchange
    def _exchange_planes(self, even):
        """((plane, slots) sent to lo, to hi), ((plane, slots) received from lo, from hi)."""
        n = self.bounds[1] - self.bounds[0]
        his, los = self._hi_slots, self._lo_slots
        if even:
            # the odd step at plane 1 pulls slots c_x = -1 from ghost 0, at plane n slots c_x = +1
            # from ghost n+1: those come from the neighbours' planes n / 1
            return ((1, his), (n, los)), ((0, los), (n + 1, his))
        return ((0, los), (n + 1, his)), ((1, his), (n, los))

    def _post(self, even: bool):
        """Pack what the neighbours need and start the messages (Irecv/Isend); returns the
        requests for :meth:`_finish`. Even (fill): planes 1 / n -> the neighbours' ghost planes;
        odd (fold): ghost planes 0 / n+1 -> the neighbours' planes n / 1."""
        t0 = time.perf_counter()
        (s_lo, s_hi), (r_lo, r_hi) = self._bufs[even]
        have = (self._lo is not None, self._hi is not None)
        if self.storage == "sparse":
            buf = self.local._buf
            plan = self._sparse_plan[even]
            for out, idx, ok in ((s_lo, plan[0], have[0]), (s_hi, plan[1], have[1])):
                if ok:
                    np.take(buf, idx, out=out)
        else:
            F2 = self.local._F2
            P = self._plane
            send, _ = self._exchange_planes(even)
            for out, (plane, slots), ok in ((s_lo, send[0], have[0]), (s_hi, send[1], have[1])):
                if ok:
                    for m, q in enumerate(slots):
                        out[m] = F2[q, plane * P:(plane + 1) * P]
        reqs = []
        if self.size > 1:
            comm = self.comm
            if have[0]:
                reqs.append(comm.Irecv(r_lo, source=self._lo, tag=_UP))
            if have[1]:
                reqs.append(comm.Irecv(r_hi, source=self._hi, tag=_DOWN))
            if have[0]:
                reqs.append(comm.Isend(s_lo, dest=self._lo, tag=_DOWN))
            if have[1]:
                reqs.append(comm.Isend(s_hi, dest=self._hi, tag=_UP))
        self.exchange_seconds += time.perf_counter() - t0
        return reqs

    def _finish(self, even: bool, reqs):
        """Wait for the messages of :meth:`_post` and unpack them."""
        t0 = time.perf_counter()
        (s_lo, s_hi), (r_lo, r_hi) = self._bufs[even]
        have = (self._lo is not None, self._hi is not None)
        if self.size == 1:
            if have[0]:  # periodic onto itself
                r_hi[...] = s_lo
                r_lo[...] = s_hi
        elif reqs:
            from mpi4py import MPI

            MPI.Request.Waitall(reqs)
        if self.storage == "sparse":
            buf = self.local._buf
            plan = self._sparse_plan[even]
            for vals, idx, ok in ((r_lo, plan[2], have[0]), (r_hi, plan[3], have[1])):
                if ok:
                    buf[idx] = vals
        else:
            F2 = self.local._F2
            P = self._plane
            _, recv = self._exchange_planes(even)
            for vals, (plane, slots), ok in ((r_lo, recv[0], have[0]), (r_hi, recv[1], have[1])):
                if ok:
                    for m, q in enumerate(slots):
                        F2[q, plane * P:(plane + 1) * P] = vals[m]
        self.exchange_seconds += time.perf_counter() - t0

    def _exchange(self, even: bool):
        self._finish(even, self._post(even))

    # ------------------------------------------------------------------ stepping
    def step(self, n=1, velocity_out=None, zero_solid=True):
        """Advance ``n`` time steps (collective); ``velocity_out`` (global, float64 (3, nx, ny,
        nz)) receives on every rank the velocity the last step's collision used, as
        :meth:`FlowSolver.step` writes it (all of it, gathered from the slabs' own buffers,
        so ``zero_solid`` changes nothing here)."""
        loc = self.local
        threads = loc.threads
        if threads is None and int(np.prod(loc.shape)) < loc.SMALL:
            threads = 1
        n = int(n)
        if velocity_out is not None:
            want = (3,) + self.shape
            if (not isinstance(velocity_out, np.ndarray) or velocity_out.shape != want
                    or velocity_out.dtype != np.float64 or not velocity_out.flags.c_contiguous):
                raise ValueError(f"velocity_out: need a C-contiguous float64 array of shape {want}")
        with numba_threads(threads):
            if velocity_out is None or n < 1:
                self._step(n)
                return
            self._step(n - 1)
            if getattr(self, "_uloc", None) is None:
                self._uloc = np.zeros((3,) + loc.shape)
            self._step(1, self._uloc)
        self._allgather_x(self._uloc, velocity_out)

    def _range_args(self, args, a, b):
        """Bulk-kernel arguments that update only the padded planes ``a .. b-1``: plane views
        ``[a-1 : b+1]`` (still C-contiguous, the same numba type) and ``nx = b - a``. None when
        the argument layout is not the one this was written for (then no overlap)."""
        q = _L.q
        loc = self.local
        nloc = loc.shape[0]
        lam = len(args) == q + 18  # force mode "fieldlam": wc, fmagic, magic_region at the end
        if len(args) not in (q + 15, q + 18) or args[q] is not loc._mask or args[q + 5] != nloc:
            return None

        def cut(x):
            return x[a - 1:b - 1] if x.shape[0] == nloc else x  # the (1, 1, 1) dummies stay

        planes = tuple(p[a - 1:b + 1] for p in args[:q])
        fields = tuple(cut(x) for x in args[q:q + 5])
        rest = tuple(args[q + 6:q + 15])
        if lam:
            rest += tuple(args[q + 15:q + 17]) + (cut(args[q + 17]),)
        return planes + fields + (b - a,) + rest

    def _nee_split(self, pb):
        """Inlet/outlet rows whose node and inner neighbours all lie on plane 1 or on plane n
        (the sent planes: filled before the messages go), and the others."""
        n = self.bounds[1] - self.bounds[0]
        P = self._plane
        m = len(pb.pb)
        pl = [np.asarray(getattr(pb, k)) // P for k in ("pb", "pf", "pff")]
        early = ((pl[0] == 1) | (pl[0] == n)) & (pl[1] == pl[0]) & (pl[2] == pl[0])

        def rows(keep):
            out = {}
            for f in dataclasses.fields(pb):
                v = getattr(pb, f.name)
                out[f.name] = np.ascontiguousarray(v[keep]) if isinstance(v, np.ndarray) and v.shape[:1] == (m,) else v
            return type(pb)(**out)

        return rows(early), rows(~early)

    def _step(self, n, uloc=None):
        """``n`` steps; ``uloc`` (3, x1 - x0, ny, nz) float64: the velocity of the last
        collision (no overlap then)."""
        if n < 1:
            return
        loc = self.local
        dense = self.storage == "dense"
        key, args = loc._bulk_args()
        even, odd = loc._bulk_kernels(key)
        pshape = loc._pshape
        F2 = loc._F2
        pb = loc._planes_bc
        ne = nee_fill_par if len(pb.pb) > loc.PARALLEL_FILL // 4 else nee_fill
        la = loc._links
        bz = bouzidi_fill_par if len(la.dirs) > loc.PARALLEL_FILL else bouzidi_fill
        bza = _fill_args(bz, loc, la)
        per = loc.periodic
        nl = self.bounds[1] - self.bounds[0]
        ranges = None
        if self.overlap and uloc is None and not (per[1] or per[2]) and self.messages_per_step:
            ranges = [self._range_args(args, a, b) for a, b in ((1, 2), (nl, nl + 1), (2, nl))]
            if any(r is None for r in ranges):
                ranges = None
        if ranges is None:
            nee = _fill_args(ne, loc, pb) if len(pb.pb) else None
            if uloc is not None:
                even_u, odd_u = loc._bulk_kernels(key, velocity=True)
                # uloc is this solver's own buffer, zeros where solid from its allocation on
                uargs = args + loc._velocity_args(uloc, zero_solid=False)
            for it in range(n):
                last = uloc is not None and it == n - 1
                if loc.time_step % 2 == 0:
                    if last:
                        even_u(*uargs)
                    else:
                        even(*args)
                    if nee:
                        ne(F2, True, *nee)
                    self._exchange(True)
                    if len(la.dirs):
                        bz(F2, True, *bza)
                    if dense and per[1]:  # z ghosts: inside the even kernel (zfill)
                        ghost_fill(F2, *pshape, 1, *loc._slots[1])
                else:
                    if last:
                        odd_u(*uargs)
                    else:
                        odd(*args)
                    if dense:
                        for a in (1, 2):
                            if per[a]:
                                ghost_fold(F2, *pshape, a, *loc._slots[a])
                    if nee:
                        ne(F2, False, *nee)
                    self._exchange(False)
                    if len(la.dirs):
                        bz(F2, False, *bza)
                loc.time_step += 1
            return
        # overlapped: the sent planes first, messages in flight while the interior updates
        first, last, middle = ranges
        e_rows, l_rows = self._nee_split(pb)
        nee_e = _fill_args(ne, loc, e_rows) if len(e_rows.pb) else None
        nee_l = _fill_args(ne, loc, l_rows) if len(l_rows.pb) else None
        for _ in range(n):
            k, flag = (even, True) if loc.time_step % 2 == 0 else (odd, False)
            k(*first)
            k(*last)
            if nee_e:
                ne(F2, flag, *nee_e)
            reqs = self._post(flag)
            k(*middle)
            if nee_l:
                ne(F2, flag, *nee_l)
            self._finish(flag, reqs)
            if len(la.dirs):
                bz(F2, flag, *bza)
            loc.time_step += 1

    @property
    def time_step(self):
        return self.local.time_step

    @property
    def threads(self):
        return self.local.threads

    @threads.setter
    def threads(self, n):
        self.local.threads = n

    @property
    def force(self):
        """This rank's part of the force field, (3, x1 - x0, ny, nz), or None."""
        return self.local.force

    # ------------------------------------------------------------------ mass levelling
    @property
    def can_level_mass(self):
        """Whether :meth:`level_mass` works (the slabs' dense layout: yes)."""
        return bool(self.local.can_level_mass)

    def interior_mass(self):
        """sum_i f_i over the interior fluid nodes of the whole lattice (collective; summed
        in the one-rank order, so :meth:`level_mass` shifts by the one-rank ``delta``)."""
        return ordered_total(plane_mass_table(self.populations(), self._report_mask))

    def interior_nodes(self):
        """Number of fluid nodes that are not inlet/outlet face nodes (whole lattice)."""
        return int(self._report_mask.sum())

    def level_mass(self, target):
        """:meth:`FlowSolver.level_mass` over all ranks (collective): the global ``delta``,
        the shift applied by every rank to its slab (ghost copies included, as the one-rank
        views see them)."""
        delta = (float(target) - self.interior_mass()) / self.interior_nodes()
        self.local._shift_density(delta)
        return delta

    @property
    def lattice_updates_per_step(self):
        return int((~self.solid).sum())

    # ------------------------------------------------------------------ fields
    def _slice(self, a, lead=0):
        a = np.asarray(a)
        if a.ndim == 0:
            return a
        x0, x1 = self.bounds
        return a[(slice(None),) * lead + (slice(x0, x1),)]

    def initialize(self, density=1.0, velocity=None):
        """Equilibrium with the given global density and velocity (see :meth:`FlowSolver.initialize`)."""
        rho = np.broadcast_to(np.asarray(density, dtype=float), self.shape)
        u = None if velocity is None else np.broadcast_to(np.asarray(velocity, float), (3,) + self.shape)
        self.local.initialize(self._slice(rho), None if u is None else self._slice(u, 1))

    def set_tau(self, tau_field):
        """Relaxation time per node, global (nx, ny, nz)."""
        t = np.asarray(tau_field)
        if t.shape != self.shape:
            raise ValueError(f"tau_field: shape {t.shape} != {self.shape}")
        self.local.set_tau(self._slice(t))

    def _allgather_x(self, local, out):
        """Assemble slabs (..., x1 - x0, ny, nz) into ``out`` (..., nx, ny, nz) on every rank."""
        if self.size == 1:
            out[...] = local
            return out
        from mpi4py import MPI

        plane = self.shape[1] * self.shape[2]
        counts = [(b - a) * plane for a, b in self.bounds_all]
        displs = [a * plane for a, _ in self.bounds_all]
        lead = out.shape[:-3]
        o = out.reshape((-1,) + self.shape)
        l_ = np.ascontiguousarray(local, dtype=np.float64).reshape((-1,) + local.shape[-3:])
        if o.dtype != np.float64 or not o.flags.c_contiguous:
            raise ValueError("out: need a C-contiguous float64 array")
        for m in range(o.shape[0]):
            self.comm.Allgatherv(np.ascontiguousarray(l_[m]), [o[m], counts, displs, MPI.DOUBLE])
        _ = lead
        return out

    # ------------------------------------------------------------------ fields for a partner
    @property
    def tau_field(self):
        """This rank's relaxation time per node (x1 - x0, ny, nz), writable in place, or None."""
        return self.local.tau_field

    def velocity_box(self, out, box=None):
        """:meth:`FlowSolver.velocity_box` of the global lattice into ``out`` on every rank
        (collective; the whole field is assembled, then the box copied)."""
        u = self.velocity()
        if box is None:
            out[...] = u
        else:
            sl = (slice(None),) + tuple(slice(lo, hi) for lo, hi in box)
            out[sl] = u[sl]
        return out

    def face_velocity(self, out):
        """:meth:`FlowSolver.face_velocity` of the global lattice (collective)."""
        if len(self._gmode):
            local = np.ascontiguousarray(self._slice(out, 1), dtype=np.float64)
            self.local.face_velocity(local)
            self._allgather_x(local, out)
        return out

    def opening_nodes(self):
        """``(faces, inner)`` global index tuples of the opening face nodes and their inner nodes."""
        return tuple(v.copy() for v in self._gfaces), tuple(v.copy() for v in self._ginner)

    def needs_mass_levelling(self):
        """:meth:`FlowSolver.needs_mass_levelling` of the global openings."""
        mode = self._gmode
        return bool(len(mode) > 0 and np.all((mode == 0) | (mode == 3)))

    def state_layout(self):
        """``(shape, dtype)`` of the gathered populations: dense, the one-rank layout; sparse,
        the slabs' buffers one after the other."""
        if self.storage == "sparse":
            return (int(sum(self._slab_sizes())),), self.dtype
        return (_L.q * global_stride(self.shape, self.dtype),), self.dtype

    def _slab_sizes(self):
        """Length of every rank's sparse population buffer (collective on first use)."""
        if getattr(self, "_sizes", None) is None:
            m = int(self.local._buf.size)
            self._sizes = [m] if self.size == 1 else [int(v) for v in self.comm.allgather(m)]
        return self._sizes

    def set_field_box(self, box):
        """:meth:`flow_lbm.interface.FlowSolverInterface.set_field_box`: a hint the slabs do not
        use (each rank's step runs its whole slab through one kernel)."""

    def set_force_magic_box(self, box, margin=None):
        """:meth:`FlowSolver.set_force_magic_box` with a global ``box`` (every rank the same):
        each rank marks its part, near-wall nodes judged on the whole lattice."""
        if self.force_magic is None:
            raise ValueError("set_force_magic_box: the solver was built without force_magic")
        m = self.MAGIC_MARGIN if margin is None else int(margin)
        new = tuple((max(0, int(lo) - m), min(n, int(hi) + m)) for (lo, hi), n in zip(box, self.shape))
        if new == self._magic_box:
            return
        x0, x1 = self.bounds
        region = self.local.magic_region

        def local(b):
            (a0, b0), rest = b[0], b[1:]
            lo, hi = max(a0, x0), min(b0, x1)
            return None if hi <= lo else (slice(lo, hi),) + tuple(slice(a, c) for a, c in rest)

        if self._magic_box is not None:
            old = local(self._magic_box)
            if old is not None:
                region[(slice(old[0].start - x0, old[0].stop - x0),) + old[1:]] = 0
        sl = local(new)
        if sl is not None:
            region[(slice(sl[0].start - x0, sl[0].stop - x0),) + sl[1:]] = self._magic_ok[sl]
        self._magic_box = new

    def density(self):
        """rho (nx, ny, nz) on every rank (collective); 1 at solid nodes."""
        return self._allgather_x(self.local.density(), np.empty(self.shape))

    def velocity(self, out=None):
        """u (3, nx, ny, nz) on every rank (collective); 0 at solid nodes."""
        o = np.empty((3,) + self.shape) if out is None else out
        return self._allgather_x(self.local.velocity(), o)

    def populations(self):
        """Pre-collision populations (19, nx, ny, nz) on every rank (collective)."""
        return self._allgather_x(self.local.populations().astype(np.float64), np.empty((_L.q,) + self.shape))

    def mass(self):
        """Total mass over the fluid nodes (collective; summed over ranks)."""
        m = self.local.mass()
        if self.size == 1:
            return m
        from mpi4py import MPI

        return float(self.comm.allreduce(m, op=MPI.SUM))

    def check_finite(self):
        """Raise :class:`runtime.errors.InstabilityError` on a non-finite fluid node (collective)."""
        rho, u = self.density(), self.velocity()
        bad = ~(np.isfinite(rho) & np.isfinite(u).all(axis=0)) & ~self.solid
        if bad.any():
            node = tuple(int(v) for v in np.argwhere(bad)[0])
            raise InstabilityError("flow_lbm: non-finite density/velocity", self.time_step,
                                   f"node {node}", f"{int(bad.sum())} bad nodes")

    # ------------------------------------------------------------------ state
    def _slab_planes(self):
        """(first global padded plane, this rank's padded planes (19, m, plane)) it contributes:
        its interior planes, plus the global ghost plane at the ends."""
        x0, x1 = self.bounds
        n = x1 - x0
        lo = 0 if self.rank == 0 else 1
        hi = n + 2 if self.rank == self.size - 1 else n + 1
        P = self._plane
        F2 = self.local._F2
        return x0 + lo, F2[:, lo * P:hi * P]

    def _fields_state(self):
        """The gathered force and tau fields (collective; filled on rank 0)."""
        extra = {}
        if self.local.force is not None:
            f = np.empty((3,) + self.shape, self.dtype) if self.rank == 0 else None
            extra["force"] = self._gather_x(self.local.force, f)
        if self.local._tau_field is not None:
            t = np.empty(self.shape, self.dtype) if self.rank == 0 else None
            extra["tau_field"] = self._gather_x(self.local._tau_field, t)
        return extra

    def state_arrays(self):
        """The global state (collective): the dict on rank 0, ``{}`` on the other ranks. Dense:
        in :meth:`FlowSolver.state_arrays`' layout; sparse: every slab's buffer in rank order
        (``slab_sizes`` their lengths), restarting with the same number of ranks."""
        if self.storage == "sparse":
            sizes = self._slab_sizes()
            mine = self.local._buf.copy()
            parts = [mine] if self.size == 1 else self.comm.gather(mine, root=0)
            extra = self._fields_state()
            if self.rank != 0:
                return {}
            return {"populations": np.concatenate(parts), "time_step": np.array(self.time_step, dtype=np.int64),
                    "slab_sizes": np.array(sizes, dtype=np.int64), **extra}
        nx, ny, nz = self.shape
        P = self._plane
        start, mine = self._slab_planes()
        x0, x1 = self.bounds
        # entries a wall link wrote into a ghost plane live, in the one-rank layout, on the
        # neighbour's (or the periodic image's) node: patch them in on odd steps
        patch = None
        if self.time_step % 2 == 1 and self._ghost_target.any():
            la = self.local._links
            k = self._ghost_target
            patch = (la.dirs[k], self._gps[k], self.local._F2[la.dirs[k], la.ps[k]])
        # on odd steps the exchanged slots of a ghost plane at a slab face inside the lattice
        # are the live copy (this rank's nodes pull them; later changes such as level_mass
        # went there), the neighbour's interior copy is stale: take the ghost's
        ghosts = []
        if self.time_step % 2 == 1:
            P = self._plane
            F2 = self.local._F2
            n = x1 - x0
            if self._lo is not None and self.rank > 0:
                ghosts.append((x0, self._lo_slots, F2[self._lo_slots, 0:P].copy()))
            if self._hi is not None and self.rank < self.size - 1:
                ghosts.append((x1 + 1, self._hi_slots, F2[self._hi_slots, (n + 1) * P:(n + 2) * P].copy()))
        parts = [(start, np.ascontiguousarray(mine), patch, ghosts)]
        if self.size > 1:
            parts = self.comm.gather(parts[0], root=0)
        extra = self._fields_state()
        if self.rank != 0:
            return {}
        stride = global_stride(self.shape, self.dtype)
        buf = np.zeros(_L.q * stride, self.dtype)
        G = buf.reshape(_L.q, stride)
        for s, arr, pt, _ in parts:
            G[:, s * P:s * P + arr.shape[1]] = arr
        for s, arr, pt, _ in parts:
            if pt is not None:
                G[pt[0], pt[1]] = pt[2]
                self._refresh_periodic_ghost(G, pt)
        for *_, gh in parts:
            for plane, slots, vals in gh:
                G[slots, plane * P:(plane + 1) * P] = vals
        d = {"populations": buf, "time_step": np.array(self.time_step, dtype=np.int64)}
        d.update(extra)
        return d

    def _refresh_periodic_ghost(self, G, pt):
        """Along a periodic x the one-rank run also holds a ghost copy of a patched entry on
        plane 1 / nx (its ``ghost_fill`` ran after the fills)."""
        if not self.periodic[0]:
            return
        nx = self.shape[0]
        P = self._plane
        slot, flat, val = pt
        plane = flat // P
        cx = _L.c[slot, 0]
        hi = (plane == 1) & (cx == 1)
        lo = (plane == nx) & (cx == -1)
        G[slot[hi], flat[hi] + nx * P] = val[hi]
        G[slot[lo], flat[lo] - nx * P] = val[lo]

    def _gather_x(self, local, out):
        if self.size == 1:
            out[...] = local
            return out
        parts = self.comm.gather(np.ascontiguousarray(local), root=0)
        if self.rank == 0:
            out[...] = np.concatenate(parts, axis=-3)
        return out

    def load_state(self, state):
        """Restore a global state (from :meth:`state_arrays` or :meth:`FlowSolver.state_arrays`,
        same case); every rank passes the same ``state``."""
        pop = np.asarray(state["populations"])
        loc = self.local
        if self.storage == "sparse":
            sizes = self._slab_sizes()
            saved = [int(v) for v in np.asarray(state.get("slab_sizes", []))]
            if saved != sizes or pop.dtype != self.dtype:
                # the number of ranks is the user's choice: a case error, one line, before any step
                raise CaseError(f"restart: the state holds {len(saved)} sparse slabs {saved} ({pop.dtype}), "
                                f"this run {self.size} {sizes} ({self.dtype}); a sparse-slab state restarts "
                                "with the same number of ranks")
            start = int(sum(sizes[:self.rank]))
            loc._buf[...] = pop[start:start + sizes[self.rank]]
        else:
            stride = global_stride(self.shape, self.dtype)
            if pop.shape != (_L.q * stride,) or pop.dtype != self.dtype:
                raise ValueError(f"load_state: populations {pop.shape} {pop.dtype} do not match "
                                 f"{(_L.q * stride,)} {self.dtype}")
            G = pop.reshape(_L.q, stride)
            x0, x1 = self.bounds
            P = self._plane
            n = x1 - x0
            loc._F2[:, :(n + 2) * P] = G[:, x0 * P:(x1 + 2) * P]
        loc.time_step = int(state["time_step"])
        if "force" in state:
            if loc.force is None:
                raise ValueError("load_state: state has a force field, solver was built without one")
            loc.force[...] = self._slice(state["force"], 1)
        if "tau_field" in state:
            loc.set_tau(self._slice(state["tau_field"]))


def solver_class(case=None, storage=None, comm=None):
    """The solver class a scene should build: :class:`DistributedFlowSolver` when ``comm`` has
    more than one rank (``python -m flow_lbm`` passes :func:`launched_comm`; no communicator is
    guessed here, so a participant of an MPMD job is never decomposed by accident), else the
    sparse or dense solver named by ``storage`` (default ``case.flow.storage`` when the case
    has it, else ``"dense"``). The distributed class is returned bound to ``comm``."""
    if storage is None:
        st = getattr(getattr(case, "flow", None), "storage", None)
        storage = getattr(st, "value", st) or "dense"
    if storage not in STORAGES:
        raise CaseError(f"flow.storage: 'dense' or 'sparse', got {storage!r}")
    c = comm
    if c is not None and c.Get_size() > 1:
        return functools.partial(DistributedFlowSolver, comm=c, storage=storage)
    if storage == "sparse":
        return SparseFlowSolver
    return _solver.FlowSolver  # looked up now: code that substitutes flow_lbm.solver.FlowSolver keeps working


def make_solver(shape, tau, *, storage="dense", comm=None, **kwargs):
    """Build the flow solver of ``storage`` (:data:`flow_lbm.interface.STORAGES`) and
    decomposition (``comm`` with several ranks: MPI slabs) for the other arguments of
    :class:`flow_lbm.solver.FlowSolver`: the one entry point behind
    :class:`flow_lbm.interface.FlowSolverInterface`."""
    return solver_class(storage=storage, comm=comm)(shape, tau, **kwargs)
