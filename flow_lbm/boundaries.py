"""Boundary conditions: wall links (Bouzidi / half-way bounce-back) and inlet/outlet planes
(non-equilibrium extrapolation), turned into the index arrays the fill kernels use.

The fills themselves are :func:`flow_lbm.kernels._aux.bouzidi_fill` and
:func:`flow_lbm.kernels._aux.nee_fill`; they run after the bulk step, on O(surface) entries,
so the bulk kernel stays branch-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import BoundaryLinks
from .lattice import D3Q19

__all__ = ["Inlet", "Outlet", "plane_nodes", "LinkArrays", "PlaneArrays", "prepare_links", "prepare_planes"]


@dataclass(frozen=True)
class Inlet:
    """Velocity inlet on the domain face normal to ``axis`` (0, 1, 2), ``side`` 'low' (index 0)
    or 'high' (index n-1).

    velocity : (3,) uniform, or (3, n_a, n_b) over the face (the two other axes in order),
    e.g. ``np.stack([u_x_profile, 0 * u, 0 * u])`` from :func:`flow_lbm.geometry.square_duct_profile`.
    reference_density : float, optional
        None (default): the velocity is imposed (density extrapolated). A value rho0 > 0:
        the mass flux is imposed, ``rho_b u_b = rho0 velocity`` (``u_b = rho0 velocity /
        rho_b``, density extrapolated as before). Openings that all impose their flux this
        way conserve the mass exactly in steady state (what enters leaves), also as
        velocity *outlets* (a velocity pointing out of the domain); imposing the velocity at
        every opening instead passes ``rho_in Q`` in and ``rho_out Q`` out, and the
        pressure drop makes the mass grow without bound.
    """

    axis: int
    side: str
    velocity: object
    reference_density: float | None = None


@dataclass(frozen=True)
class Outlet:
    """Outlet on the face normal to ``axis``, ``side`` 'low' or 'high': pressure outlet
    (prescribed ``density``, velocity extrapolated from the inner neighbour), or with
    ``density=None`` a zero-gradient outlet (density and velocity extrapolated; it fixes no
    pressure level, so the mass of a run with velocity inlets drifts)."""

    axis: int
    side: str
    density: float | None = 1.0


def plane_nodes(shape, axis, side):
    """Unpadded (m, 3) indices of the nodes of a face, and the inward normal (3,) int."""
    if side not in ("low", "high"):
        raise ValueError(f"boundary side must be 'low' or 'high', got {side!r}")
    idx = 0 if side == "low" else shape[axis] - 1
    others = [a for a in range(3) if a != axis]
    g = np.meshgrid(np.arange(shape[others[0]]), np.arange(shape[others[1]]), indexing="ij")
    nodes = np.zeros((g[0].size, 3), dtype=np.int64)
    nodes[:, axis] = idx
    nodes[:, others[0]] = g[0].ravel()
    nodes[:, others[1]] = g[1].ravel()
    normal = np.zeros(3, dtype=np.int64)
    normal[axis] = 1 if side == "low" else -1
    return nodes, normal


def _wrap(x, shape, periodic):
    x = x.copy()
    for a in range(3):
        if periodic[a]:
            x[..., a] %= shape[a]
    return x


def _inside(x, shape):
    ok = np.ones(x.shape[:-1], dtype=bool)
    for a in range(3):
        ok &= (x[..., a] >= 0) & (x[..., a] < shape[a])
    return ok


def padded_flat(x, shape):
    """Flat index in the one-ghost-layer padded plane of (possibly ghost, -1..n) nodes x."""
    nyp, nzp = shape[1] + 2, shape[2] + 2
    return ((x[..., 0] + 1) * nyp + (x[..., 1] + 1)) * nzp + (x[..., 2] + 1)


@dataclass
class LinkArrays:
    dirs: np.ndarray
    px: np.ndarray
    ps: np.ndarray
    pxm: np.ndarray
    pbo: np.ndarray
    pbe: np.ndarray
    ca: np.ndarray
    cb: np.ndarray
    cc: np.ndarray
    upstream: np.ndarray  # bool, x - c_i is a fluid node (unpadded use)
    xm: np.ndarray        # unpadded wrapped x - c_i


def prepare_links(links: BoundaryLinks, shape, periodic, solid, dtype, lattice=D3Q19,
                  scheme="cli") -> LinkArrays:
    r"""Padded indices and interpolation coefficients of the wall-link fill (its docstring).

    The fill writes ``f_ibar(x) = ca A + cb B + cc C`` with ``A = f*_i(x)``,
    ``B = f*_i(x - c_i)``, ``C = f*_ibar(x)`` (post-collision) for the link from fluid node x
    along c_i to the wall at ``x + q c_i``. ``scheme``:

    * ``"cli"`` (default): central linear interpolation (Ginzburg & d'Humieres, Phys. Rev. E
      68, 066614, 2003; Ginzburg, Verhaeghe & d'Humieres, Commun. Comput. Phys. 3, 427,
      2008), ``ca = 1``, ``cb = -cc = (1 - 2q)/(1 + 2q)``. Its coefficients pair B and C
      with opposite signs, so with TRT the steady closure depends on the collision only
      through Lambda, not on tau: the wall sits where it sits for any viscosity at fixed
      Lambda (tests/validation/test_flow_duct.py: duct flow rate at q = 0.3 for tau 0.6,
      0.8, 1.2 the same within 2 %).
    * ``"bfl"``: Bouzidi, Firdaouss & Lallemand (Phys. Fluids 13, 3452, 2001), q < 1/2:
      ``ca = 2q, cb = 1 - 2q``; q >= 1/2: ``ca = 1/(2q), cc = (2q - 1)/(2q)``. Its closure
      mixes the relaxation rates: at fixed Lambda the wall moves with tau (the duct's flow
      rate error at q = 0.3, 32 across: 2.1e-4 at tau 0.6, 3.5e-3 at 1.2).

    Both are half-way bounce-back at q = 1/2 (``ca = 1``, ``cb = cc = 0`` exactly). Where
    ``x - c_i`` is not a fluid node, q < 1/2 falls back to half-way and q >= 1/2 to the BFL
    form, which need no B.
    """
    if scheme not in ("cli", "bfl"):
        raise ValueError(f"wall scheme: 'cli' or 'bfl', got {scheme!r}")
    c = lattice.c
    x = links.nodes.astype(np.int64)
    ci = c[links.dirs]
    q = np.asarray(links.q, dtype=float)
    if len(q) and (q.min() <= 0 or q.max() > 1):
        raise ValueError("boundary_links: q must lie in (0, 1]")
    s = _wrap(x + ci, shape, periodic)
    xm = _wrap(x - ci, shape, periodic)
    up = _inside(xm, shape)
    up[up] = ~solid[tuple(xm[up].T)]
    ca = np.where(q < 0.5, np.where(up, 2 * q, 1.0), 1 / (2 * q))
    cb = np.where((q < 0.5) & up, 1 - 2 * q, 0.0)
    cc = np.where(q >= 0.5, (2 * q - 1) / (2 * q), 0.0)
    if scheme == "cli":
        k = np.where(q == 0.5, 0.0, (1 - 2 * q) / (1 + 2 * q))
        ca = np.where(up, 1.0, ca)
        cb = np.where(up, k, cb)
        cc = np.where(up, 0.0 - k, cc)  # +0.0 at q = 1/2: bounce-back bit for bit
    px, ps, pxm = padded_flat(x, shape), padded_flat(s, shape), padded_flat(xm, shape)
    pbo = np.where(up, pxm, px)
    pbe = np.where(up, px, ps)
    return LinkArrays(links.dirs.astype(np.int64), px, ps, pxm, pbo, pbe,
                      ca.astype(dtype), cb.astype(dtype), cc.astype(dtype), up, xm)


@dataclass
class PlaneArrays:
    nodes: np.ndarray  # unpadded (m, 3)
    pb: np.ndarray
    pf: np.ndarray
    pff: np.ndarray
    R: np.ndarray
    Rff: np.ndarray
    T: np.ndarray
    ub: np.ndarray
    rhob: np.ndarray
    mode: np.ndarray


def prepare_planes(inlets, outlets, shape, periodic, solid, dtype, lattice=D3Q19) -> PlaneArrays:
    """Index arrays of the non-equilibrium-extrapolation fill for all inlet and outlet faces."""
    c = lattice.c
    nodes_all, nb_all, nbb_all, ub_all, rho_all, mode_all = [], [], [], [], [], []
    for kind, items in ((0, inlets), (1, outlets)):
        for bc in items:
            if periodic[bc.axis]:
                raise ValueError(f"{type(bc).__name__} on axis {bc.axis}: that axis is periodic")
            if shape[bc.axis] < 4:
                raise ValueError(f"{type(bc).__name__} on axis {bc.axis}: need at least 4 nodes along it")
            nodes, normal = plane_nodes(shape, bc.axis, bc.side)
            others = [a for a in range(3) if a != bc.axis]
            ub = np.zeros((len(nodes), 3))
            if kind == 0:
                v = np.asarray(bc.velocity, dtype=float)
                if v.shape == (3,):
                    ub[:] = v
                elif v.shape == (3, shape[others[0]], shape[others[1]]):
                    ub[:] = v[:, nodes[:, others[0]], nodes[:, others[1]]].T
                else:
                    raise ValueError(f"Inlet.velocity: shape {v.shape}, expected (3,) or "
                                     f"(3, {shape[others[0]]}, {shape[others[1]]})")
            keep = ~solid[tuple(nodes.T)]
            nodes, ub = nodes[keep], ub[keep]
            nodes_all.append(nodes)
            nb_all.append(np.broadcast_to(nodes + normal, nodes.shape))
            nbb_all.append(np.broadcast_to(nodes + 2 * normal, nodes.shape))
            ub_all.append(ub)
            if kind == 0:
                dens = bc.reference_density
                if dens is not None and not dens > 0:
                    raise ValueError(f"Inlet.reference_density: must be > 0, got {dens}")
                mode = 0 if dens is None else 3
            else:
                dens = bc.density
                mode = 1 if dens is not None else 2
            rho_all.append(np.full(len(nodes), 1.0 if dens is None else dens))
            mode_all.append(np.full(len(nodes), mode, dtype=np.int64))
    if not nodes_all:
        z = np.zeros(0, np.int64)
        zq = np.zeros((0, lattice.q), np.int64)
        return PlaneArrays(np.zeros((0, 3), np.int64), z, z, z, zq, zq, zq, np.zeros((0, 3), dtype),
                           np.zeros(0, dtype), z)
    nodes = np.concatenate(nodes_all)
    nf = np.concatenate(nb_all)
    nff = np.concatenate(nbb_all)
    R = _wrap(nf[:, None, :] + c[None], shape, periodic)
    Rff = _wrap(nff[:, None, :] + c[None], shape, periodic)
    T = _wrap(nodes[:, None, :] + c[None], shape, periodic)
    return PlaneArrays(nodes, padded_flat(nodes, shape), padded_flat(nf, shape), padded_flat(nff, shape),
                       padded_flat(R, shape), padded_flat(Rff, shape), padded_flat(T, shape),
                       np.concatenate(ub_all).astype(dtype),
                       np.concatenate(rho_all).astype(dtype), np.concatenate(mode_all))
