"""The D3Q19 flow solver: state, step loop, macroscopic fields on demand.

Populations live in one aligned buffer, one padded 3-D plane (nx+2, ny+2, nz+2) per
velocity (one ghost layer), each plane's start offset by 64 bytes from a 4 KiB multiple so
the 19 streams do not collide in the same cache sets. The step uses the AA access pattern
(one buffer, updated in place; even and odd steps differ): see :func:`flow_lbm.kernels.bulk_kernel`
(generated from :mod:`flow_lbm.kernels._generate` when first needed, into ``build/generated/``).
After the bulk kernel, small kernels fill the wall links (Bouzidi), the inlet/outlet faces
(non-equilibrium extrapolation) and the periodic ghost layers.
"""

from __future__ import annotations

import numpy as np

from runtime.errors import InstabilityError
from runtime.numba_env import numba_threads

from .boundaries import padded_flat, plane_nodes, prepare_links, prepare_planes
from .collision import WALL_MAGIC, equilibrium, get_collision
from .geometry import BoundaryLinks
from .kernels import (bouzidi_fill, bouzidi_fill_par, bulk_kernel, copy_entries, ghost_fill, ghost_fold,
                      nee_fill, nee_fill_par)
from .lattice import D3Q19
from .mass import ordered_total, plane_mass_table
from .moments import face_kernel, parity_planes, velocity_box_dense

__all__ = ["FlowSolver"]

_L = D3Q19


def boundary_setup(inlets, outlets, boundary_links, shape, periodic, solid, dtype):
    """What every storage and decomposition builds its boundaries from: the inlet/outlet
    arrays (:func:`flow_lbm.boundaries.prepare_planes`, padded dense indices), the mask of
    their face nodes, and the wall links that do not start on a face node (refused when one
    starts at a solid node).

    Returns
    -------
    (PlaneArrays, ndarray bool (nx, ny, nz), BoundaryLinks)
    """
    pbc = prepare_planes(inlets, outlets, shape, periodic, solid, dtype)
    plane_mask = np.zeros(shape, bool)
    if len(pbc.nodes):
        plane_mask[tuple(pbc.nodes.T)] = True
    links = boundary_links
    if links is None:
        links = BoundaryLinks(np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0))
    keep = ~plane_mask[tuple(links.nodes.T)] if len(links) else np.zeros(0, bool)
    links = links.select(keep)
    if len(links) and solid[tuple(links.nodes.T)].any():
        raise ValueError("boundary_links: a link starts at a solid node")
    return pbc, plane_mask, links


class FlowSolver:
    """D3Q19 lattice-Boltzmann flow solver.

    Parameters
    ----------
    shape : (nx, ny, nz) lattice nodes.
    tau : float, relaxation time (> 1/2); nu = (tau - 1/2)/3.
    collision : 'bgk' or 'trt' (any name in :data:`flow_lbm.collision.COLLISIONS` with a kernel).
    magic : TRT magic parameter Lambda = (tau+ - 1/2)(tau- - 1/2); default 3/16.
    dtype : np.float64 (default) or np.float32.
    solid : optional bool mask (nx, ny, nz); solid nodes carry no force and are not reported.
    boundary_links : :class:`flow_lbm.geometry.BoundaryLinks` (from ``links_from_sdf``/``duct``).
    wall_scheme : 'cli' (default) or 'bfl': the interpolation of the wall links off q = 1/2
        (:func:`flow_lbm.boundaries.prepare_links`; with TRT only 'cli' keeps the wall where
        it is when tau changes at fixed Lambda).
    periodic : three bools.
    inlets, outlets : sequences of :class:`flow_lbm.boundaries.Inlet` / ``Outlet``.
    body_force : uniform force density (3,).
    force_field : allocate :attr:`force` (3, nx, ny, nz), added to ``body_force``.
    tau_field : optional (nx, ny, nz) relaxation time per node.
    force_magic : optional float, TRT with ``force_field`` only: the magic parameter of the
        nodes marked in :attr:`magic_region` (uint8, (nx, ny, nz), all 0 at first; see
        :meth:`set_force_magic_box`); every other node keeps ``magic``. The steady forced TRT
        solution is the finite-difference one plus the local term
        ``(2/3)(Lambda - 3/8) F / nu`` (tests/validation/test_ib_force_sheet.py), so a region
        around an immersed membrane relaxed with :func:`flow_lbm.ib.sheet_magic` moves the
        membrane as a uniform ``force_magic`` would, while walls outside it keep the
        wall-exact ``magic`` (docs/validation/capsule_shear.md, "One configuration"). Costs
        one uint8 read per node in the bulk kernel.
    threads : numba threads for the bulk kernel. None: numba's default for lattices of at
        least ``SMALL`` nodes, 1 thread below (a parallel region on a tiny lattice costs more
        than it gains, and far more on a loaded machine). The caller's setting is restored
        after each :meth:`step`.
    """

    storage = "dense"
    """Population storage (:mod:`flow_lbm.interface`): one padded plane per velocity."""
    SMALL = 65536
    PARALLEL_FILL = 20000
    MAGIC_MARGIN = 8
    """Nodes added on each side of the box :meth:`set_force_magic_box` marks."""
    MAGIC_WALL_LAYERS = 2
    """Wall-link nodes and their neighbours up to this many layers never take ``force_magic``."""

    def __init__(self, shape, tau, collision="bgk", magic=WALL_MAGIC, dtype=np.float64, solid=None,
                 boundary_links=None, periodic=(True, True, True), inlets=(), outlets=(),
                 body_force=(0.0, 0.0, 0.0), force_field=False, tau_field=None, threads=None,
                 force_magic=None, wall_scheme="cli"):
        self._set_parameters(shape, tau, collision, magic, dtype, solid, periodic, threads)
        self._set_force_magic(force_magic, force_field)
        nx, ny, nz = self.shape
        self.lattice_updates_per_step = int(self._mask.sum())
        self.body_force = np.asarray(body_force, dtype=float).reshape(3)

        # population buffer
        self._pshape = (nx + 2, ny + 2, nz + 2)
        P = int(np.prod(self._pshape))
        isz = self.dtype.itemsize
        stride = -(-P * isz // 4096) * 4096 // isz + 64 // isz
        self._stride = stride
        raw = np.zeros(_L.q * stride + 64 // isz, dtype=self.dtype)
        off = (-raw.ctypes.data % 64) // isz
        self._buf = raw[off:off + _L.q * stride]
        self._F2 = self._buf.reshape(_L.q, stride)
        self.planes = tuple(self._F2[q, :P].reshape(self._pshape) for q in range(_L.q))

        self._dummy3 = np.zeros((1, 1, 1), dtype=self.dtype)
        self.force = np.zeros((3,) + self.shape, dtype=self.dtype) if force_field else None
        self._tau_field = None
        self._field_box = None
        if tau_field is not None:
            self.set_tau(tau_field)

        # boundaries
        self._planes_bc = self._set_boundaries(inlets, outlets, boundary_links)
        self._links = prepare_links(self.links, self.shape, self.periodic, self.solid, self.dtype,
                                    scheme=wall_scheme)
        self._check_open_faces()
        self._opp = _L.opposite.copy()
        self._c = _L.c.copy()
        self._w = _L.w.copy()
        self._slots = [(np.nonzero(_L.c[:, a] == 1)[0].astype(np.int64),
                        np.nonzero(_L.c[:, a] == -1)[0].astype(np.int64)) for a in range(3)]
        self._zfill = self.periodic[2]
        self._touch = self._touch_up_entries() if self._zfill else (np.zeros(0, np.int64),) * 3
        self._init_magic_region()
        self.initialize()

    def _set_force_magic(self, force_magic, force_field):
        """Validate and store ``force_magic`` (TRT with a force field only)."""
        self.force_magic = None
        if force_magic is not None:
            if not force_field or self.model.kernel_key != "trt":
                raise ValueError("force_magic: needs collision='trt' and force_field=True")
            if not float(force_magic) > 0:
                raise ValueError(f"force_magic: the TRT parameter must be > 0, got {force_magic}")
            self.force_magic = float(force_magic)

    def _init_magic_region(self, allowed=None):
        """:attr:`magic_region` all 0 and the nodes that may take ``force_magic``
        (``allowed``, default :meth:`_force_magic_allowed`), with ``force_magic`` only."""
        if self.force_magic is not None:
            self.magic_region = np.zeros(self.shape, np.uint8)
            self._magic_ok = self._force_magic_allowed() if allowed is None else allowed
            self._magic_box = None

    def _force_magic_allowed(self):
        """uint8 (nx, ny, nz): 1 at fluid nodes farther than :attr:`MAGIC_WALL_LAYERS` - 1
        (Chebyshev distance) from every wall-link node, 0 elsewhere."""
        near = np.zeros(self.shape, bool)
        if len(self.links):
            near[tuple(self.links.nodes.T)] = True
            for _ in range(self.MAGIC_WALL_LAYERS - 1):
                grown = near.copy()
                for a in range(3):
                    for d in (1, -1):
                        sh = np.roll(near, d, axis=a)
                        if not self.periodic[a]:
                            sl = [slice(None)] * 3
                            sl[a] = slice(0, 1) if d == 1 else slice(-1, None)
                            sh[tuple(sl)] = False
                        grown |= sh
                near = grown
        return (~self.solid & ~near).astype(np.uint8)

    def set_force_magic_box(self, box, margin=None):
        """Mark :attr:`magic_region` on ``box`` ``((lo0, hi0), (lo1, hi1), (lo2, hi2))``
        (half-open, e.g. the delta supports of a membrane) grown by ``margin`` nodes
        (default :attr:`MAGIC_MARGIN`) and clipped to the lattice, except at solid nodes and
        near walls (:attr:`MAGIC_WALL_LAYERS`); the previous box is cleared. A no-op when
        the grown box is unchanged, O(box) otherwise.

        The margin is there because in 3-D the membrane's velocity depends on Lambda some
        nodes beyond its support (in 1-D the force nodes alone suffice): a sphere's radial
        l = 2 mobility at a = 4 is 9.4 / 4.3 / 3.5 % short of the exact one with margins
        0 / 4 / 8, against 3.3 % with a uniform ``force_magic`` (3/16: 25 %;
        docs/validation/capsule_shear.md, "One configuration").
        """
        if self.force_magic is None:
            raise ValueError("set_force_magic_box: the solver was built without force_magic")
        m = self.MAGIC_MARGIN if margin is None else int(margin)
        new = tuple((max(0, int(lo) - m), min(n, int(hi) + m)) for (lo, hi), n in zip(box, self.shape))
        if new == self._magic_box:
            return
        if self._magic_box is not None:
            self.magic_region[tuple(slice(lo, hi) for lo, hi in self._magic_box)] = 0
        sl = tuple(slice(lo, hi) for lo, hi in new)
        self.magic_region[sl] = self._magic_ok[sl]
        self._magic_box = new

    def set_field_box(self, box):
        """:meth:`flow_lbm.interface.FlowSolverInterface.set_field_box`: record the hint. The
        dense kernel runs over the whole lattice in one pass and does not use it; the sparse
        storage steps the runs outside on the plain kernel (``SparseFlowSolver._field_runs``)."""
        self._field_box = None if box is None else tuple((int(lo), int(hi)) for lo, hi in box)

    # ------------------------------------------------------------------ set-up helpers
    def _set_boundaries(self, inlets, outlets, boundary_links):
        """The openings and wall links every storage shares (:func:`boundary_setup`): sets
        ``links``, the face-node mask and indices, the report mask; returns the opening
        arrays in padded dense indices."""
        pbc, plane_mask, links = boundary_setup(inlets, outlets, boundary_links, self.shape, self.periodic,
                                                self.solid, self.dtype)
        self._plane_mask = plane_mask
        pshape = tuple(n + 2 for n in self.shape)
        self._pl_nodes = tuple(pbc.nodes.T)
        self._pl_f = tuple(np.array(np.unravel_index(pbc.pf, pshape)) - 1)
        self._pl_ff = tuple(np.array(np.unravel_index(pbc.pff, pshape)) - 1)
        self._pl_inlet = pbc.mode == 0
        self._pl_mode = pbc.mode
        self._pl_velocity = None  # face-velocity tables, built on first use
        self._planes_padded = pbc  # in padded dense indices, whatever the storage maps them to
        self.links = links
        self._report_mask = ~self.solid & ~plane_mask
        return pbc

    def _set_parameters(self, shape, tau, collision, magic, dtype, solid, periodic, threads):
        """Validate and store the parameters every storage layout shares."""
        self.shape = tuple(int(n) for n in shape)
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise ValueError(f"shape: need three positive sizes, got {shape}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float64, np.float32):
            raise ValueError(f"dtype: float64 or float32, got {self.dtype}")
        self._dt = "f64" if self.dtype == np.float64 else "f32"
        self.model = get_collision(collision)
        self.collision = collision
        self.magic = float(magic)
        if not self.magic > 0:
            raise ValueError(f"magic: the TRT parameter must be > 0, got {magic}")
        if self.model.kernel_key not in ("bgk", "trt"):
            raise ValueError(f"collision {collision!r}: no generated fast kernel for it")
        if float(tau) <= 0.5:
            raise ValueError(f"tau: must be > 0.5, got {tau}")
        self.tau = float(tau)
        self.periodic = tuple(bool(p) for p in periodic)
        self.threads = threads
        self.time_step = 0
        self.solid = np.zeros(self.shape, bool) if solid is None else np.asarray(solid, bool).copy()
        if self.solid.shape != self.shape:
            raise ValueError(f"solid: shape {self.solid.shape} != {self.shape}")
        self._mask = (~self.solid).astype(np.uint8)

    def _check_open_faces(self):
        """Refuse fluid nodes on a non-periodic face with a link out of the domain that no
        wall link, inlet or outlet covers (they would read undefined populations)."""
        nx, ny, nz = self.shape
        have = {}
        for i in range(1, _L.q):
            sel = self.links.dirs == i
            have[i] = set(np.ravel_multi_index(tuple(self.links.nodes[sel].T), self.shape).tolist())
        for a in range(3):
            if self.periodic[a]:
                continue
            for side in ("low", "high"):
                nodes, normal = plane_nodes(self.shape, a, side)
                nodes = nodes[~self.solid[tuple(nodes.T)] & ~self._plane_mask[tuple(nodes.T)]]
                if not len(nodes):
                    continue
                flat = np.ravel_multi_index(tuple(nodes.T), self.shape)
                for i in range(1, _L.q):
                    if _L.c[i] @ normal >= 0:
                        continue
                    missing = [f for f in flat.tolist() if f not in have[i]]
                    if missing:
                        node = np.unravel_index(missing[0], self.shape)
                        raise ValueError(f"open boundary: node {tuple(int(v) for v in node)} on the "
                                         f"non-periodic face axis={a} {side} has no wall link, inlet or outlet "
                                         f"along direction {tuple(_L.c[i])}")

    def _touch_up_entries(self):
        """(slot, src, dst) of the entries the before-odd fills write at z = 0 or nz - 1 whose
        periodic z-ghost images the even kernel (``zfill``) had already written."""
        nz = self.shape[2]
        targets = []
        la = self._links
        if len(la.dirs):
            x = self.links.nodes
            s_nodes = x + _L.c[la.dirs]
            for a in range(2):
                if self.periodic[a]:
                    s_nodes[:, a] %= self.shape[a]
            s_nodes[:, 2] %= nz
            targets.append((la.dirs, s_nodes))
        pb = self._planes_bc
        if len(pb.nodes):
            m = len(pb.nodes)
            slots = np.tile(_L.opposite, m)
            nodes = np.repeat(pb.nodes, _L.q, axis=0)
            targets.append((slots, nodes))
        if not targets:
            return (np.zeros(0, np.int64),) * 3
        slot = np.concatenate([t[0] for t in targets]).astype(np.int64)
        node = np.concatenate([t[1] for t in targets])
        cz = _L.c[slot, 2]
        lo = (node[:, 2] == 0) & (cz == 1)
        hi = (node[:, 2] == nz - 1) & (cz == -1)
        sel = lo | hi
        src = node[sel]
        dst = src.copy()
        dst[lo[sel], 2] = nz
        dst[hi[sel], 2] = -1
        return slot[sel], padded_flat(src, self.shape), padded_flat(dst, self.shape)

    def _scal(self, x):
        return self.dtype.type(x)

    def set_tau(self, tau_field):
        """Switch to (or update) a relaxation time per node, (nx, ny, nz), all > 1/2."""
        t = np.asarray(tau_field, dtype=self.dtype)
        if t.shape != self.shape:
            raise ValueError(f"tau_field: shape {t.shape} != {self.shape}")
        if not np.all(t[~self.solid] > 0.5):
            raise ValueError("tau_field: every fluid value must be > 0.5")
        if self._tau_field is None:
            self._tau_field = np.ascontiguousarray(t).copy()
        else:
            self._tau_field[...] = t

    def _views(self):
        """The pre-collision populations f_i(x, t) at the interior nodes as 19 views: slot i
        at x (even time_step, natural layout), or slot ibar at x - c_i (odd time_step: what the
        odd step will pull)."""
        nx, ny, nz = self.shape
        out = []
        for q in range(_L.q):
            if self.time_step % 2 == 0:
                out.append(self.planes[q][1:nx + 1, 1:ny + 1, 1:nz + 1])
            else:
                cx, cy, cz = _L.c[q]
                out.append(self.planes[_L.opposite[q]][1 - cx:nx + 1 - cx, 1 - cy:ny + 1 - cy, 1 - cz:nz + 1 - cz])
        return out

    def _total_force(self):
        F = np.broadcast_to(self.body_force.reshape(3, 1, 1, 1), (3,) + self.shape).astype(float)
        if self.force is not None:
            F = F + self.force
        return F * self._mask

    # ------------------------------------------------------------------ state
    def initialize(self, density=1.0, velocity=None):
        """Set the populations to equilibrium with the given density and (physical) velocity.

        The populations get f^eq(rho, u - F/(2 rho)) so that the half-force-corrected
        velocity is exactly ``velocity`` at t = 0. Only at an even time step.
        """
        if self.time_step % 2:
            raise RuntimeError("initialize: only at an even time step")
        rho = np.broadcast_to(np.asarray(density, dtype=float), self.shape)
        u = np.zeros((3,) + self.shape)
        if velocity is not None:
            u = np.broadcast_to(np.asarray(velocity, float), (3,) + self.shape)
        u = u - 0.5 * self._total_force() / rho
        feq = equilibrium(rho, u)
        rest = _L.w
        for q in range(_L.q):
            self.planes[q][...] = rest[q]
            self.planes[q][1:-1, 1:-1, 1:-1] = feq[q]

    def populations(self):
        """Pre-collision populations f_i(x, t) (19, nx, ny, nz), a copy."""
        return np.stack(self._views())

    def _face_density(self, rho):
        """The density the NEE fill used at each inlet/outlet face node (its docstring),
        from the interior densities ``rho``: the populations stored at a face node are
        the ones it sends inwards, not a state of its own, so its moments are not the
        boundary values."""
        mode = self._planes_bc.mode
        return np.where((mode == 0) | (mode == 3), 2 * rho[self._pl_f] - rho[self._pl_ff],
                        np.where(mode == 1, self._planes_bc.rhob, rho[self._pl_f]))

    def density(self):
        """rho = sum_i f_i (nx, ny, nz); 1 at solid nodes; at inlet/outlet face nodes the
        density their condition defines (extrapolated / prescribed)."""
        rho = sum(v.astype(float) for v in self._views())
        rho[self.solid] = 1.0
        if len(self._pl_inlet):  # face nodes: the value their boundary condition defines
            rho[self._pl_nodes] = self._face_density(rho)
        return rho

    def velocity(self, out=None):
        """u = (sum_i f_i c_i + F/2)/rho (Guo), (3, nx, ny, nz); 0 at solid nodes; at inlet
        and outlet face nodes the velocity their condition defines: the prescribed one
        (velocity openings), ``rho0 u_prescribed / rho_b`` (mass-flux openings, with
        ``rho_b`` of :meth:`density`), or the one extrapolated from the inner node
        (pressure and extrapolation outlets)."""
        views = self._views()
        rho = sum(v.astype(float) for v in views)
        j = np.zeros((3,) + self.shape)
        for q in range(1, _L.q):
            for a in range(3):
                if _L.c[q, a]:
                    j[a] += _L.c[q, a] * views[q]
        u = (j + 0.5 * self._total_force()) / np.where(self.solid, 1.0, rho)
        u[:, self.solid] = 0.0
        if len(self._pl_inlet):  # face nodes: prescribed (inlet) or extrapolated (outlet) velocity
            pb = self._planes_bc
            rb = self._face_density(rho)
            scale = np.where(pb.mode == 3, pb.rhob.astype(float) / np.where(pb.mode == 3, rb, 1.0), 1.0)
            ub = np.where(((pb.mode == 0) | (pb.mode == 3))[None], pb.ub.T.astype(float) * scale,
                          u[(slice(None),) + self._pl_f])
            u[(slice(None),) + self._pl_nodes] = ub
        if out is not None:
            out[...] = u
            return out
        return u

    # ------------------------------------------------------------------ fields for a partner
    @property
    def tau_field(self):
        """The relaxation time per node (nx, ny, nz) the next step reads, writable in place
        (the viscosity contrast updates it on the membrane's box), or None (scalar tau)."""
        return self._tau_field

    def _force_arrays(self):
        """The force field, or zeros of its shape (kept) when built without one."""
        if self.force is not None:
            return self.force
        if getattr(self, "_zero_force", None) is None:
            self._zero_force = np.zeros((3,) + self.shape, self.dtype)
        return self._zero_force

    def velocity_box(self, out, box=None):
        """:meth:`velocity` into ``out`` (float64 (3, nx, ny, nz)) on ``box = ((lo0, hi0),
        (lo1, hi1), (lo2, hi2))`` or everywhere (None), in one numba pass over the box
        (:func:`flow_lbm.moments.velocity_box_dense`) and the opening face nodes when the box
        reaches the lattice's faces. Equal to :meth:`velocity` to round-off (tested)."""
        plane, offset = parity_planes(self.time_step, self.shape)
        f = self._force_arrays()
        b = self.body_force
        whole = box is None
        if whole:
            box = tuple((0, n) for n in self.shape)
        F2 = self._F2
        planes = [F2[plane[q]] for q in range(_L.q)]
        velocity_box_dense(*planes, offset, f[0], f[1], f[2], float(b[0]), float(b[1]), float(b[2]),
                           self._mask, box[0][0], box[0][1], box[1][0], box[1][1], box[2][0], box[2][1], out)
        # opening face nodes lie on the lattice's outer planes: a box off them has none
        if whole or any(lo == 0 or hi == n for (lo, hi), n in zip(box, self.shape)):
            self.face_velocity(out)
        return out

    def _pop_index(self, nodes):
        """Flat index within a population row of the lattice positions ``nodes`` (m, 3),
        unpadded, possibly one step beyond a face (dense: the padded index, ghosts included)."""
        return padded_flat(nodes, self.shape)

    def _face_tables(self):
        """(slot, index of f_i at the inner node f, at ff) of the face-velocity kernel at this
        parity, and its fixed arguments; built once per parity."""
        if self._pl_velocity is None:
            f = np.stack(self._pl_f, 1).astype(np.int64)
            ff = np.stack(self._pl_ff, 1).astype(np.int64)
            m = len(f)
            tables = []
            for parity in (0, 1):
                plane, _ = parity_planes(parity, self.shape)
                # f_i of node x lives in slot plane[i] at x (even) or at x - c_i (odd)
                shift = _L.c if parity else np.zeros_like(_L.c)
                idx_f = np.stack([self._pop_index(f - shift[q]) for q in range(_L.q)]).astype(np.int64)
                idx_ff = np.stack([self._pop_index(ff - shift[q]) for q in range(_L.q)]).astype(np.int64)
                tables.append((plane, np.ascontiguousarray(idx_f), np.ascontiguousarray(idx_ff)))
            pb = self._planes_bc
            fixed = (np.ascontiguousarray(self._pl_mode), np.ascontiguousarray(pb.ub, dtype=np.float64),
                     np.ascontiguousarray(pb.rhob, dtype=np.float64),
                     *(np.ascontiguousarray(v) for v in (*self._pl_nodes, *self._pl_f)))
            self._pl_velocity = (tables, fixed, (np.empty(m), np.empty(m)))
        tables, fixed, scratch = self._pl_velocity
        return tables[self.time_step % 2], fixed, scratch

    def face_velocity(self, out):
        """The inlet/outlet face nodes of ``out`` as :meth:`velocity` reports them now (the
        prescribed opening velocities, or the inner node's for pressure / extrapolation
        outlets, which must be in ``out`` already); nothing else is touched."""
        if len(self._pl_mode):
            (plane, idx_f, idx_ff), fixed, scratch = self._face_tables()
            mode, ub, rhob, ni, nj, nk, fi, fj, fk = fixed
            face_kernel(self._F2, plane, idx_f, idx_ff, mode, ub, rhob, ni, nj, nk, fi, fj, fk, out, *scratch)
        return out

    def opening_nodes(self):
        """``(faces, inner)``: index tuples ``(i, j, k)`` of the inlet/outlet face nodes and of
        the inner node each one extrapolates from (copies)."""
        return tuple(v.copy() for v in self._pl_nodes), tuple(v.copy() for v in self._pl_f)

    def needs_mass_levelling(self):
        """Whether the lattice has openings and none fixes the density (velocity or mass-flux
        openings everywhere), so the interior mass drifts unless :meth:`level_mass` holds it."""
        mode = self._pl_mode
        return bool(len(mode) > 0 and np.all((mode == 0) | (mode == 3)))

    def state_layout(self):
        """``(shape, dtype)`` of ``state_arrays()["populations"]`` (what a saved state must
        match: the whole padded buffer of this lattice and precision)."""
        return self._buf.shape, self._buf.dtype

    def mass(self):
        """Total mass over the fluid nodes (inlet/outlet face nodes count their BC density)."""
        return float(self.density()[~self.solid].sum())

    def interior_mass(self):
        """sum_i f_i over the fluid nodes that are not inlet/outlet face nodes: the mass the
        lattice update conserves (face nodes hold only what they send inwards), summed in the
        order of :mod:`flow_lbm.mass` (the same bits in every storage and at any thread
        count)."""
        return ordered_total(self._plane_mass())

    def _plane_mass(self):
        """``P[q, i]`` of :mod:`flow_lbm.mass` for this storage."""
        return plane_mass_table(self._views(), self._report_mask)

    @property
    def can_level_mass(self):
        """Whether :meth:`level_mass` works for this population layout (dense, or the
        fluid-node list of :class:`flow_lbm.sparse.SparseFlowSolver`)."""
        return type(self)._views is _DENSE_VIEWS or hasattr(self, "_shift_runs")

    def _shift_density(self, delta):
        """f_i += delta w_i at every interior fluid node (:meth:`level_mass`), in either AA
        layout: slot i at x (even time_step) or slot ibar at x - c_i (odd)."""
        m = self._report_mask
        if type(self)._views is _DENSE_VIEWS:
            for q, v in enumerate(self._views()):
                v[m] += self.dtype.type(delta * _L.w[q])
            return
        if not hasattr(self, "_shift_runs"):
            raise NotImplementedError(f"{type(self).__name__}: no density shift for this layout")
        self._shift_runs(np.array([delta * w for w in _L.w], dtype=self.dtype))

    def interior_nodes(self):
        """Number of fluid nodes that are not inlet/outlet face nodes."""
        return int(self._report_mask.sum())

    def level_mass(self, target):
        """Restore the interior mass to ``target`` with a uniform density change.

        Adds ``delta w_i`` to every population of every interior fluid node,
        ``delta = (target - M) / N`` (:meth:`interior_mass` M over its
        :meth:`interior_nodes` N): the density level (pressure level ``delta / 3``) moves
        uniformly, the momentum ``sum_i f_i c_i`` and every gradient are unchanged, so the
        flow is not disturbed (the velocity changes by ``-u delta / rho``). For openings
        that fix no density (velocity/mass-flux openings everywhere,
        :class:`flow_lbm.boundaries.Inlet`), whose residual flux errors would otherwise make
        the mass drift slowly. Costs about one step: call it every ``k`` steps, at the same
        absolute steps in a run and its restart. A distributed solver needs the global M
        and N (sums over ranks) and the local shift.

        Returns
        -------
        float
            ``delta``.
        """
        if not self.can_level_mass:
            raise NotImplementedError(f"{type(self).__name__}.level_mass: not for this layout")
        delta = (float(target) - self.interior_mass()) / self.interior_nodes()
        self._shift_density(delta)
        return delta

    def state_arrays(self):
        """Everything a bitwise restart needs (copies): ``populations`` (the whole padded
        1-D buffer, ghosts included, layout fixed by shape and dtype), ``time_step`` (its
        parity selects the AA layout), and ``force`` / ``tau_field`` when present. The
        uniform body force, tau and the geometry are set-up, not state."""
        d = {"populations": self._buf.copy(), "time_step": np.array(self.time_step, dtype=np.int64)}
        if self.force is not None:
            d["force"] = self.force.copy()
        if self._tau_field is not None:
            d["tau_field"] = self._tau_field.copy()
        return d

    def load_state(self, state):
        """Restore what :meth:`state_arrays` returned (same shape, dtype and set-up)."""
        pop = np.asarray(state["populations"])
        if pop.shape != self._buf.shape or pop.dtype != self._buf.dtype:
            raise ValueError(f"load_state: populations {pop.shape} {pop.dtype} do not match "
                             f"{self._buf.shape} {self._buf.dtype}")
        self._buf[...] = pop
        self.time_step = int(state["time_step"])
        if "force" in state:
            if self.force is None:
                raise ValueError("load_state: state has a force field, solver was built without one")
            self.force[...] = state["force"]
        if "tau_field" in state:
            self.set_tau(state["tau_field"])

    def check_finite(self):
        """Raise :class:`runtime.errors.InstabilityError` naming the step and the first fluid
        node whose density or velocity is not finite (call every k steps, not every step)."""
        rho = self.density()
        u = self.velocity()
        bad = ~(np.isfinite(rho) & np.isfinite(u).all(axis=0)) & ~self.solid
        if bad.any():
            node = tuple(int(v) for v in np.argwhere(bad)[0])
            raise InstabilityError("flow_lbm: non-finite density/velocity", self.time_step, f"node {node}",
                            f"{int(bad.sum())} bad nodes")

    # ------------------------------------------------------------------ stepping
    def _bulk_args(self):
        nx, ny, nz = self.shape
        if self.force is not None:
            fmode = "field" if getattr(self, "force_magic", None) is None else "fieldlam"
        elif np.any(self.body_force != 0):
            fmode = "uniform"
        else:
            fmode = "none"
        tmode = "field" if self._tau_field is not None else "scalar"
        wa, wb = self.model.rates(self.tau, self.magic)
        f = self.force if self.force is not None else None
        fx, fy, fz = (f[0], f[1], f[2]) if f is not None else (self._dummy3,) * 3
        tf = self._tau_field if self._tau_field is not None else self._dummy3
        s = self._scal
        args = (*self.planes, self._mask, fx, fy, fz, tf, nx, ny, nz, s(wa), s(wb), s(self.magic),
                s(self.body_force[0]), s(self.body_force[1]), s(self.body_force[2]), self._zfill)
        if fmode == "fieldlam":
            args += (s(self.model.rates(self.tau, self.force_magic)[1]), s(self.force_magic),
                     self.magic_region)
        return (self.model.kernel_key, fmode, tmode), args

    def _velocity_args(self, out, zero_solid=True):
        """The velocity-output arguments of the bulk kernels for ``out`` (3, nx, ny, nz) (the
        dense kernels write every node, so ``zero_solid`` changes nothing here)."""
        return out[0], out[1], out[2]

    def _bulk_kernels(self, key, velocity=False):
        """(even, odd) bulk kernels of this storage for ``key`` of :meth:`_bulk_args`."""
        return (bulk_kernel("even", *key, self._dt, velocity=velocity),
                bulk_kernel("odd", *key, self._dt, velocity=velocity))

    def step(self, n=1, velocity_out=None, zero_solid=True):
        """Advance ``n`` time steps.

        ``velocity_out`` (optional, float64 (3, nx, ny, nz), C-contiguous) receives the
        velocity the collision of the last of the ``n`` steps used: the Guo velocity
        ``u = (sum_i f_i c_i + F/2)/rho`` of the state at the start of that step with that
        step's force, 0 at solid nodes, i.e. what :meth:`velocity` returned just before it
        (at inlet/outlet face nodes the bulk formula instead of the prescribed value). It
        is written by the fused bulk kernel, at the cost of three stores per node instead of
        a separate pass over the populations. ``zero_solid``: see
        :meth:`flow_lbm.interface.FlowSolverInterface.step` (this storage writes every node).

        Even step: bulk kernel (local collide, results stored in the opposite slot; fills the
        periodic z ghosts row by row), then the before-odd fills: inlet/outlet faces (NEE),
        wall links (Bouzidi, written into the solid/ghost slot the odd step pulls), ghost
        touch-ups, periodic x/y ghosts. Odd step: bulk kernel (pull from neighbours, collide,
        push to neighbours), fold the ghost layers back onto their periodic images, then the
        before-even fills (NEE, Bouzidi into the fluid node's own slot). After either, the
        state is complete: :meth:`velocity` etc. are valid at any time step.
        """
        threads = self.threads
        if threads is None and int(np.prod(self.shape)) < self.SMALL:
            threads = 1
        if velocity_out is not None:
            velocity_out = self._check_velocity_out(velocity_out)
        with numba_threads(threads):
            self._step(int(n), velocity_out, zero_solid)

    def _check_velocity_out(self, out):
        want = (3,) + tuple(self.shape)
        if (not isinstance(out, np.ndarray) or out.shape != want or out.dtype != np.float64
                or not out.flags.c_contiguous or not out.flags.writeable):
            got = (f"{out.shape} {out.dtype}" if isinstance(out, np.ndarray)
                   else type(out).__name__)
            raise ValueError(f"velocity_out: need a writable C-contiguous float64 array of shape "
                             f"{want}, got {got}")
        return out

    def _step(self, n, velocity_out=None, zero_solid=True):
        key, args = self._bulk_args()
        even, odd = self._bulk_kernels(key)
        if velocity_out is not None:
            uargs = args + self._velocity_args(velocity_out, zero_solid)
            even_u, odd_u = self._bulk_kernels(key, velocity=True)
        pshape = self._pshape
        la, pb = self._links, self._planes_bc
        has_links, has_planes = len(la.dirs) > 0, len(pb.pb) > 0
        bz = bouzidi_fill_par if len(la.dirs) > self.PARALLEL_FILL else bouzidi_fill
        ne = nee_fill_par if len(pb.pb) > self.PARALLEL_FILL // 4 else nee_fill
        touch = self._touch
        bz_args = (la.dirs, self._opp, la.px, la.ps, la.pxm, la.pbo, la.pbe, la.ca, la.cb, la.cc)
        nee_args = (pb.pb, pb.pf, pb.pff, pb.R, pb.Rff, pb.T, pb.ub, pb.rhob, pb.mode)
        for it in range(n):
            last = velocity_out is not None and it == n - 1
            if self.time_step % 2 == 0:
                if last:
                    even_u(*uargs)
                else:
                    even(*args)
                if has_planes:
                    ne(self._F2, True, *nee_args)
                if has_links:
                    bz(self._F2, True, *bz_args)
                if len(touch[0]):
                    copy_entries(self._F2, *touch)
                for a in range(2):  # z ghosts: filled row by row inside the even kernel (zfill)
                    if self.periodic[a]:
                        ghost_fill(self._F2, *pshape, a, *self._slots[a])
            else:
                if last:
                    odd_u(*uargs)
                else:
                    odd(*args)
                for a in range(3):
                    if self.periodic[a]:
                        ghost_fold(self._F2, *pshape, a, *self._slots[a])
                if has_planes:
                    ne(self._F2, False, *nee_args)
                if has_links:
                    bz(self._F2, False, *bz_args)
            self.time_step += 1


_DENSE_VIEWS = FlowSolver._views
