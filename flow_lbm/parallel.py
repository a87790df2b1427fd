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

Fields (:meth:`DistributedFlowSolver.density`, ``velocity``, ``mass``) are assembled on every
rank (Allgatherv: every rank takes the same decisions in :func:`flow_lbm.scenes.run_scene`);
:meth:`DistributedFlowSolver.state_arrays` gathers the global state to rank 0 in exactly the
layout of :meth:`FlowSolver.state_arrays`, so a checkpoint written with any K (or by the
one-rank :class:`FlowSolver`) restarts with any other K.
"""

from __future__ import annotations

import time
import types

import numpy as np

from runtime.numba_env import numba_threads

from .boundaries import prepare_links, prepare_planes
from .geometry import BoundaryLinks
from .kernels import bouzidi_fill, bouzidi_fill_par, bulk_kernel, ghost_fill, ghost_fold, nee_fill, nee_fill_par
from .lattice import D3Q19
from .solver import FlowSolver
from .sparse import fill_args as _fill_args

__all__ = ["slab_bounds", "DistributedFlowSolver", "SlabSolver", "world", "launched_comm", "solver_class",
           "NullWriter", "is_root"]

_L = D3Q19
_DOWN, _UP = 11, 12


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
    import os
    import sys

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


class SlabSolver(FlowSolver):
    """The :class:`FlowSolver` of one slab; its x ghost planes are filled by a halo exchange.

    Built by :class:`DistributedFlowSolver` (use that). The boundary arrays are those of the
    global lattice translated to the slab, with x left unwrapped (indices -1 and n are the
    ghost planes) so that a link across the slab face reads/writes the ghost plane.
    """

    def _check_open_faces(self):
        # the global faces are checked by DistributedFlowSolver on the global geometry
        return None


class DistributedFlowSolver:
    """The flow solver decomposed into slabs along x over the ranks of ``comm``.

    Same parameters and public API as :class:`flow_lbm.solver.FlowSolver`, with global
    arrays (``solid``, ``tau_field``, inlet velocities, ``initialize``'s fields) on every
    rank; in addition

    Parameters
    ----------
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
        nodes is free). Not with y or z periodic.

    Attributes
    ----------
    rank, size : int
    bounds : (x0, x1) of this rank's slab.
    messages_per_step, bytes_per_message : int
        Messages this rank sends per time step (its neighbours) and their size.
    exchange_seconds : float
        Wall time spent in the halo exchange so far (packing, waiting, unpacking).
    local : SlabSolver
        This rank's solver; ``local.force`` (3, x1 - x0, ny, nz) is this rank's part of the
        force field.
    solid : bool (nx, ny, nz), global.
    """

    storage = "dense"  # the state layout is the dense solver's

    def __init__(self, shape, tau, collision="bgk", magic=3 / 16, dtype=np.float64, solid=None,
                 boundary_links=None, periodic=(True, True, True), inlets=(), outlets=(),
                 body_force=(0.0, 0.0, 0.0), force_field=False, tau_field=None, threads=None,
                 comm=None, min_planes=4, overlap=True):
        self.overlap = bool(overlap)
        self.comm = launched_comm() if comm is None else comm
        self.rank = 0 if self.comm is None else self.comm.Get_rank()
        self.size = 1 if self.comm is None else self.comm.Get_size()
        self.shape = tuple(int(n) for n in shape)
        nx, ny, nz = self.shape
        self.periodic = tuple(bool(p) for p in periodic)
        if self.periodic[2] and (len(inlets) + len(outlets) or (boundary_links is not None and len(boundary_links))):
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
        gplanes = prepare_planes(inlets, outlets, self.shape, self.periodic, self.solid, self.dtype)
        plane_mask = np.zeros(self.shape, bool)
        if len(gplanes.nodes):
            plane_mask[tuple(gplanes.nodes.T)] = True
        links = boundary_links
        if links is None:
            links = BoundaryLinks(np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0))
        keep = ~plane_mask[tuple(links.nodes.T)] if len(links) else np.zeros(0, bool)
        links = links.select(keep)
        if len(links) and self.solid[tuple(links.nodes.T)].any():
            raise ValueError("boundary_links: a link starts at a solid node")
        glinks = prepare_links(links, self.shape, self.periodic, self.solid, self.dtype)
        FlowSolver._check_open_faces(types.SimpleNamespace(
            shape=self.shape, periodic=self.periodic, solid=self.solid, _plane_mask=plane_mask, links=links))
        self._report_mask = ~self.solid & ~plane_mask

        tf = None if tau_field is None else np.asarray(tau_field)[x0:x1]
        sel = (links.nodes[:, 0] >= x0) & (links.nodes[:, 0] < x1) if len(links) else np.zeros(0, bool)
        loc_links = BoundaryLinks(links.nodes[sel] - np.array([x0, 0, 0]), links.dirs[sel], links.q[sel])
        self.local = SlabSolver((x1 - x0, ny, nz), tau, collision=collision, magic=magic, dtype=dtype,
                                solid=self.solid[x0:x1], boundary_links=loc_links,
                                periodic=(False,) + self.periodic[1:], inlets=self._local_bcs(inlets),
                                outlets=self._local_bcs(outlets), body_force=body_force,
                                force_field=force_field, tau_field=tf, threads=threads)
        self.body_force = self.local.body_force
        # the slab solver sees x - c_i beyond its faces as outside the lattice: take the global
        # link arrays instead, translated to the slab (x unwrapped: ghost planes 0 and n + 1)
        la = self._translate_links(glinks, sel, links.nodes[sel, 0] - x0)
        self.local._links = la
        n = x1 - x0
        self._check_slab(la.ps, "wall links")
        self._check_slab(la.pxm, "wall links")
        pb = self.local._planes_bc
        for name in ("pb", "pf", "pff", "R", "Rff", "T"):
            if hasattr(pb, name):
                self._check_slab(getattr(pb, name), "inlets/outlets", inner=name in ("pf", "pff"))
        self._gps = glinks.ps[sel]  # the one-rank layout's target of each local link (state gathering)
        P = self.local._pshape[1] * self.local._pshape[2]
        plane = la.ps // P
        self._ghost_target = (plane == 0) | (plane == n + 1)
        self._setup_exchange()
        self.initialize()

    def _translate_links(self, gl, sel, ref):
        """The global :class:`~flow_lbm.boundaries.LinkArrays` rows ``sel`` in slab indices:
        padded flat index fields (int, one per link) and node coordinates ((L, 3) int) move
        to the slab, x taken as the image nearest to the link's node (local x ``ref``)."""
        import dataclasses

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
        import dataclasses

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
        nx = self.shape[0]
        r, k = self.rank, self.size
        per = self.periodic[0]
        lo = r - 1 if r > 0 else (k - 1 if per else None)
        hi = r + 1 if r < k - 1 else (0 if per else None)
        self._lo, self._hi = lo, hi
        hi_slots, lo_slots = self.local._slots[0]  # c_x = +1, c_x = -1
        self._hi_slots, self._lo_slots = hi_slots, lo_slots
        _, nyp, nzp = self.local._pshape
        self._plane = nyp * nzp
        m = len(lo_slots)
        dt = self.dtype
        self._sbuf = [np.zeros((m, self._plane), dt), np.zeros((m, self._plane), dt)]  # to lo, to hi
        self._rbuf = [np.zeros((m, self._plane), dt), np.zeros((m, self._plane), dt)]  # from lo, from hi
        self.exchange_seconds = 0.0  # wall time spent packing, exchanging and unpacking
        self.messages_per_step = int(lo is not None) + int(hi is not None)
        self.bytes_per_message = m * self._plane * dt.itemsize
        _ = nx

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
        F2 = self.local._F2
        P = self._plane
        send, _ = self._exchange_planes(even)
        s_lo, s_hi = self._sbuf
        r_lo, r_hi = self._rbuf
        have = (self._lo is not None, self._hi is not None)
        for buf, (plane, slots), ok in ((s_lo, send[0], have[0]), (s_hi, send[1], have[1])):
            if ok:
                for m, q in enumerate(slots):
                    buf[m] = F2[q, plane * P:(plane + 1) * P]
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
        F2 = self.local._F2
        P = self._plane
        _, recv = self._exchange_planes(even)
        s_lo, s_hi = self._sbuf
        r_lo, r_hi = self._rbuf
        have = (self._lo is not None, self._hi is not None)
        if self.size == 1:
            if have[0]:  # periodic onto itself
                r_hi[...] = s_lo
                r_lo[...] = s_hi
        elif reqs:
            from mpi4py import MPI

            MPI.Request.Waitall(reqs)
        for buf, (plane, slots), ok in ((r_lo, recv[0], have[0]), (r_hi, recv[1], have[1])):
            if ok:
                for m, q in enumerate(slots):
                    F2[q, plane * P:(plane + 1) * P] = buf[m]
        self.exchange_seconds += time.perf_counter() - t0

    def _exchange(self, even: bool):
        self._finish(even, self._post(even))

    # ------------------------------------------------------------------ stepping
    def step(self, n=1):
        """Advance ``n`` time steps (collective)."""
        loc = self.local
        threads = loc.threads
        if threads is None and int(np.prod(loc.shape)) < loc.SMALL:
            threads = 1
        with numba_threads(threads):
            self._step(int(n))

    def _range_args(self, args, a, b):
        """Bulk-kernel arguments that update only the padded planes ``a .. b-1``: plane views
        ``[a-1 : b+1]`` (still C-contiguous, the same numba type) and ``nx = b - a``. None when
        the argument layout is not the one this was written for (then no overlap)."""
        q = _L.q
        loc = self.local
        nloc = loc.shape[0]
        if len(args) != q + 15 or args[q] is not loc._mask or args[q + 5] != nloc:
            return None

        def cut(x):
            return x[a - 1:b - 1] if x.shape[0] == nloc else x  # the (1, 1, 1) dummies stay

        planes = tuple(p[a - 1:b + 1] for p in args[:q])
        fields = tuple(cut(x) for x in args[q:q + 5])
        return planes + fields + (b - a,) + tuple(args[q + 6:])

    def _nee_split(self, pb):
        """Inlet/outlet rows whose node and inner neighbours all lie on plane 1 or on plane n
        (the sent planes: filled before the messages go), and the others."""
        import dataclasses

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

    def _step(self, n):
        loc = self.local
        key, args = loc._bulk_args()
        even = bulk_kernel("even", *key, loc._dt)
        odd = bulk_kernel("odd", *key, loc._dt)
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
        if self.overlap and not (per[1] or per[2]) and self.messages_per_step:
            ranges = [self._range_args(args, a, b) for a, b in ((1, 2), (nl, nl + 1), (2, nl))]
            if any(r is None for r in ranges):
                ranges = None
        if ranges is None:
            nee = _fill_args(ne, loc, pb) if len(pb.pb) else None
            for _ in range(n):
                if loc.time_step % 2 == 0:
                    even(*args)
                    if nee:
                        ne(F2, True, *nee)
                    self._exchange(True)
                    if len(la.dirs):
                        bz(F2, True, *bza)
                    if per[1]:  # z ghosts: inside the even kernel (zfill)
                        ghost_fill(F2, *pshape, 1, *loc._slots[1])
                else:
                    odd(*args)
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
        views = self.populations()
        m = self._report_mask
        return float(sum(v[m].sum(dtype=np.float64) for v in views))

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
    def _buf(self):
        """Shape and dtype of the one-rank population buffer (a zero-stride view holding no
        data: for layout checks such as :func:`flow_lbm.background.lookup`; the state itself
        is :meth:`state_arrays`)."""
        return np.broadcast_to(np.zeros(1, self.dtype), (_L.q * global_stride(self.shape, self.dtype),))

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
            from runtime.errors import InstabilityError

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

    def state_arrays(self):
        """The global state in :meth:`FlowSolver.state_arrays`' layout (collective): the dict
        on rank 0, ``{}`` on the other ranks."""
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
        extra = {}
        if self.local.force is not None:
            f = np.empty((3,) + self.shape, self.dtype) if self.rank == 0 else None
            extra["force"] = self._gather_x(self.local.force, f)
        if self.local._tau_field is not None:
            t = np.empty(self.shape, self.dtype) if self.rank == 0 else None
            extra["tau_field"] = self._gather_x(self.local._tau_field, t)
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
        stride = global_stride(self.shape, self.dtype)
        pop = np.asarray(state["populations"])
        if pop.shape != (_L.q * stride,) or pop.dtype != self.dtype:
            raise ValueError(f"load_state: populations {pop.shape} {pop.dtype} do not match "
                             f"{(_L.q * stride,)} {self.dtype}")
        G = pop.reshape(_L.q, stride)
        x0, x1 = self.bounds
        P = self._plane
        n = x1 - x0
        loc = self.local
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
    c = comm
    if c is not None and c.Get_size() > 1:
        if storage == "sparse":
            from runtime.errors import CaseError

            raise CaseError("flow.storage: sparse storage runs on one rank only (no MPI decomposition yet)")
        import functools

        return functools.partial(DistributedFlowSolver, comm=c)
    if storage == "sparse":
        from .sparse import SparseFlowSolver

        return SparseFlowSolver
    if storage != "dense":
        from runtime.errors import CaseError

        raise CaseError(f"flow.storage: 'dense' or 'sparse', got {storage!r}")
    from . import solver as _solver

    return _solver.FlowSolver  # looked up now: code that substitutes flow_lbm.solver.FlowSolver keeps working
