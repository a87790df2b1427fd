"""Immersed-boundary operators: velocity interpolation and force spreading.

The membrane (a Lagrangian point set ``X_p``) talks to the lattice (Eulerian nodes
``x``, spacing ``h = 1``) through a regularised delta function that is a tensor
product of a one-dimensional kernel,

    delta_h(x - X) = phi(x - X) phi(y - Y) phi(z - Z)

(Peskin, *Acta Numerica* 11, 479-517, 2002, eqs. 5.1-5.4). With it

* interpolation:  ``U(X_p) = sum_x u(x) delta_h(x - X_p)``            (Peskin eq. 4.8)
* spreading:      ``f(x)  += sum_p F_p delta_h(x - X_p)``              (Peskin eq. 4.7)

(``F_p`` is a force, ``f`` a force density; with ``h = 1`` both carry the same numbers.)
Both use the same weights, so the operators are adjoint,
``sum_p U(X_p) . F_p = sum_x u(x) . f(x)``, to round-off.

Kernels (registry :data:`KERNELS`, selected by name):

================  =====  ===========================================================  ===========
name              width  phi(r), r = |distance| in lattice units                       1st moment
================  =====  ===========================================================  ===========
``cosine4``       4      (1 + cos(pi r / 2)) / 4,  r <= 2  (Peskin 2002 eq. 6.27)        no
``peskin4``       4      (3 - 2r + sqrt(1 + 4r - 4r^2)) / 8,  r <= 1;                    yes
                         (5 - 2r - sqrt(-7 + 12r - 4r^2)) / 8,  1 <= r <= 2
                         (Peskin 2002 eq. 6.25)
``roma3``         3      (1 + sqrt(1 - 3r^2)) / 3,  r <= 1/2;                            yes
                         (5 - 3r - sqrt(1 - 3(1 - r)^2)) / 6,  1/2 <= r <= 3/2
                         (Roma, Peskin & Berger, J. Comput. Phys. 153, 509, 1999)
``linear2``       2      1 - r,  r <= 1  (trilinear)                                      yes
================  =====  ===========================================================  ===========

All four satisfy the zeroth-moment condition ``sum_j phi(r - j) = 1`` exactly, so a
constant field is interpolated exactly and spreading conserves the total force. The
kernels with the first-moment condition ``sum_j (r - j) phi(r - j) = 0`` also interpolate
a linear field exactly and conserve the total torque ``sum x x f(x) = sum_p X_p x F_p``;
the cosine kernel does not (its first moment reaches about 0.02 lattice units).

Boundaries. Along a periodic axis the support wraps around (index modulo ``n``) and the
point coordinate may lie anywhere. Along a bounded axis, support nodes outside
``0 .. n-1`` are never read or written. The rule for the weights that are lost there
(and for nodes excluded by an optional ``mask``, e.g. solid nodes) is ``boundary``:

* ``"renormalize"`` (default): the remaining weights are divided by their sum, so a
  constant field is still interpolated exactly and the spread force is conserved (the
  first moment is not, near the edge);
* ``"truncate"``: the remaining weights are used as they are (the lost share of the
  force is dropped; interpolation is biased towards zero near the edge).

Either way interpolation and spreading stay adjoint. A point whose whole support lies
outside (or is masked) is an error (:class:`ValueError` naming the first such point).

Cost and the fast path: :class:`Support` computes the support of a point set once (first
nodes and the ``3 W`` kernel values in closed form, ``W`` the width: one square root per axis
for peskin4), with the points sorted by x slab and y node; its :meth:`Support.interpolate`
and :meth:`Support.spread` then visit the ``W^3`` support nodes, the four contiguous z nodes
of a row as one vector operation. Interpolation runs in parallel over points; spreading in
parallel by colouring (slabs at least ``W`` nodes wide, every other slab at once, so no two
threads write the same node, and every node receives its contributions in an order that does
not depend on the thread count: deterministic); the three calls share one partition of the
slabs among the threads. In a coupled step the points do not move between spreading and
interpolation: one ``update`` per step serves both, with no allocation while the point count
stays the same. :func:`interpolate` and :func:`spread` build a Support per call. Measured
(``bench/ib.py``, ``bench/results/ib.json``) on the shared 2-core machine, 4098 points on a
sphere of radius 16 in the (280, 40, 280) cross-slot lattice, peskin4, medians: the
reference pair (:func:`_interpolate_reference` + :func:`_spread_reference`, weights
evaluated twice per point per operator, serial spreading) 1.8 ms at one thread; one Support
per step, update + interpolate + spread in sequence, 0.53 ms at one thread (0.06 + 0.11 +
0.25 ms run alone) and 0.29 ms at two (0.07 + 0.05 + 0.14 ms); with the coupler's fluid mask
0.32 ms at two. The previous Support (scalar loops, twelve kernel evaluations per point,
rows in point order), timed side by side with a copy of it: 1.2 ms (one thread) and 0.86 ms
(two) in sequence, 3.1 and 1.9 ms with the mask (every masked point took the general loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from llvmlite import ir
from numba import get_num_threads, njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = [
    "KERNELS",
    "DeltaKernel",
    "kernel_names",
    "phi",
    "sheet_magic",
    "interpolate",
    "spread",
    "Support",
]

RENORMALIZE = 0
TRUNCATE = 1
_BOUNDARY = {"renormalize": RENORMALIZE, "truncate": TRUNCATE}


@dataclass(frozen=True)
class DeltaKernel:
    """A one-dimensional regularised delta kernel in the registry.

    Parameters
    ----------
    name : str
        Registry name.
    code : int
        Integer passed to the numba kernels.
    width : int
        Support width in lattice nodes (``phi(r) = 0`` for ``|r| >= width / 2``).
    first_moment : bool
        Whether ``sum_j (r - j) phi(r - j) = 0`` holds for every ``r`` (linear fields
        interpolated exactly, torque conserved by spreading).
    reference : str
        Where the kernel is defined.
    """

    name: str
    code: int
    width: int
    first_moment: bool
    reference: str


KERNELS: dict[str, DeltaKernel] = {
    "cosine4": DeltaKernel("cosine4", 0, 4, False, "Peskin 2002, Acta Numerica 11, eq. 6.27"),
    "peskin4": DeltaKernel("peskin4", 1, 4, True, "Peskin 2002, Acta Numerica 11, eq. 6.25"),
    "roma3": DeltaKernel("roma3", 2, 3, True, "Roma, Peskin & Berger 1999, JCP 153, 509"),
    "linear2": DeltaKernel("linear2", 3, 2, True, "trilinear hat function"),
}


def sheet_magic(name: str, samples: int = 64) -> float:
    """TRT magic parameter that makes a force sheet move at its sharp-interface velocity.

    A planar sheet at ``z0`` carrying a tangential force ``f`` per area, spread with the
    kernel, drives the steady shear flow ``nu u'' = -f delta(z - z0)``. Two first-order
    errors meet at the sheet:

    * the delta kernel: with the standard second-order discretisation
      ``nu (u_{k+1} - 2 u_k + u_{k-1}) = -F_k`` (the finite-difference IB method), the
      interpolated velocity ``sum_k w_k u_k`` falls short of the sharp sheet's ``u(z0)`` by
      ``(f / nu) (1/2) sum_jk w_j w_k |j - k|`` (the exact discrete Green's function
      ``-|d|/2`` of the 1D Laplacian, unbounded limit);
    * the TRT collision: its steady state for this flow is the finite-difference solution plus
      a local term, ``u = u_FD + (2/3)(Lambda - 3/8) F / nu`` (measured to round-off for D3Q19
      with Guo forcing, every tau and Lambda, in tests/validation/test_ib_force_sheet.py; BGK is
      TRT with ``Lambda = (tau - 1/2)^2``), which adds ``(2/3)(Lambda - 3/8)(f/nu) sum w_k^2``
      to the interpolated velocity.

    They cancel at ``Lambda* = 3/8 + (3/4) sum_jk w_j w_k |j - k| / sum_k w_k^2``; the value
    depends a little on the sheet's position between nodes, and the mean over ``samples``
    positions is returned: 1.90 for ``peskin4`` and ``cosine4`` (1.875-1.918 over positions),
    1.17 for ``roma3``, 0.80 for ``linear2`` (0.375-1.125: the trilinear kernel is not
    translation invariant enough for one value to serve). With the wall-exact ``Lambda = 3/16``
    a peskin4 sheet moves ``(2/3)(1.90 - 3/16)(3/8) f/nu = 0.43 f/nu`` too slowly; on a capsule
    of radius a this under-estimates the membrane's restoring velocity by O(1/a), which shows
    as excess deformation (docs/validation/capsule_shear.md).

    Parameters
    ----------
    name : str
        Kernel name in :data:`KERNELS`.
    samples : int
        Sheet positions (equally spaced in one lattice spacing) averaged over.

    Returns
    -------
    float
    """
    k = _kernel(name)
    j = np.arange(-k.width, k.width + 2, dtype=float)
    values = []
    for off in np.arange(samples) / samples:
        w = phi(name, j - off)
        values.append(3.0 / 8.0 + 0.75 * float(w @ np.abs(j[:, None] - j[None, :]) @ w)
                      / float(w @ w))
    return float(np.mean(values))


def kernel_names() -> tuple[str, ...]:
    """Names of the registered delta kernels."""
    return tuple(KERNELS)


def _kernel(name: str) -> DeltaKernel:
    try:
        return KERNELS[name]
    except KeyError:
        raise ValueError(
            f"unknown delta kernel {name!r}; known: {', '.join(KERNELS)}"
        ) from None


@njit(cache=True, nogil=True)
def _phi(code, r):
    """One-dimensional kernel ``phi(r)`` for the kernel ``code`` (see module table)."""
    a = abs(r)
    if code == 0:
        if a < 2.0:
            return 0.25 * (1.0 + np.cos(0.5 * np.pi * a))
        return 0.0
    if code == 1:
        if a < 1.0:
            return 0.125 * (3.0 - 2.0 * a + np.sqrt(1.0 + 4.0 * a - 4.0 * a * a))
        if a < 2.0:
            return 0.125 * (5.0 - 2.0 * a - np.sqrt(max(-7.0 + 12.0 * a - 4.0 * a * a, 0.0)))
        return 0.0
    if code == 2:
        if a < 0.5:
            return (1.0 + np.sqrt(1.0 - 3.0 * a * a)) / 3.0
        if a < 1.5:
            b = 1.0 - a
            return (5.0 - 3.0 * a - np.sqrt(max(1.0 - 3.0 * b * b, 0.0))) / 6.0
        return 0.0
    if a < 1.0:
        return 1.0 - a
    return 0.0


@njit(cache=True, nogil=True)
def _phi_array(code, r, out):
    for i in range(r.size):
        out[i] = _phi(code, r[i])


def phi(name: str, r) -> np.ndarray:
    """Evaluate the one-dimensional kernel ``name`` at the distances ``r``.

    Parameters
    ----------
    name : str
        Kernel name in :data:`KERNELS`.
    r : array_like
        Distances in lattice units.

    Returns
    -------
    ndarray
        ``phi(r)``, same shape as ``r``.
    """
    k = _kernel(name)
    r = np.ascontiguousarray(r, dtype=np.float64)
    out = np.empty_like(r)
    _phi_array(k.code, r.reshape(-1), out.reshape(-1))
    return out


@njit(cache=True, nogil=True)
def _axis_weights(code, width, x):
    """First support index and the ``width`` weights along one axis.

    ``i0 = ceil(x - width / 2)``; weight ``a`` belongs to node ``i0 + a`` and equals
    ``phi(x - i0 - a)``. Returned as a 4-tuple (unused entries zero), so no array is
    allocated.
    """
    i0 = int(np.ceil(x - 0.5 * width))
    d = x - i0
    w0 = _phi(code, d)
    w1 = _phi(code, d - 1.0)
    w2 = _phi(code, d - 2.0) if width > 2 else 0.0
    w3 = _phi(code, d - 3.0) if width > 3 else 0.0
    return i0, (w0, w1, w2, w3)


@njit(cache=True, nogil=True)
def _wrap(i, n, periodic):
    """Index ``i`` on an axis of ``n`` nodes: wrapped if periodic, -1 if outside."""
    if periodic:
        i = i % n
        return i
    if i < 0 or i >= n:
        return -1
    return i


@njit(cache=True, nogil=True)
def _point_norm(code, width, px, py, pz, nx, ny, nz, perx, pery, perz, mask, use_mask, mode):
    """Normalisation factor of one point's weights: ``1 / sum(kept weights)`` or 1.

    Returns 0.0 when no weight is kept (the caller reports the point).
    """
    ix, wx = _axis_weights(code, width, px)
    iy, wy = _axis_weights(code, width, py)
    iz, wz = _axis_weights(code, width, pz)
    if not use_mask:
        inside = (perx or (ix >= 0 and ix + width <= nx)) and (
            pery or (iy >= 0 and iy + width <= ny)) and (
            perz or (iz >= 0 and iz + width <= nz))
        if inside:
            return 1.0
    full = True
    s = 0.0
    for a in range(width):
        i = _wrap(ix + a, nx, perx)
        for b in range(width):
            j = _wrap(iy + b, ny, pery)
            for c in range(width):
                k = _wrap(iz + c, nz, perz)
                w = wx[a] * wy[b] * wz[c]
                if i < 0 or j < 0 or k < 0:
                    full = False
                    continue
                if use_mask and mask[i, j, k] == 0:
                    full = False
                    continue
                s += w
    if full:
        return 1.0
    if s <= 0.0:
        return 0.0
    if mode == 0:
        return 1.0 / s
    return 1.0


@njit(cache=True, nogil=True, parallel=True)
def _interpolate_reference(u, points, out, code, width, perx, pery, perz, mask, use_mask, mode):
    """Interpolate a vector lattice field at points.

    ``U_p = norm_p * sum_x u(x) phi(x - X_p) phi(y - Y_p) phi(z - Z_p)`` over the kept
    support nodes (Peskin 2002, eq. 4.8; ``norm_p`` per the boundary rule of the module).
    Returns the number of points with no kept support node and the first of them
    (``-1`` when none). The first implementation (weights evaluated twice per point), kept
    as the reference the tests and ``bench/ib.py`` compare :class:`Support` against.
    """
    ncomp = u.shape[0]
    nx, ny, nz = u.shape[1], u.shape[2], u.shape[3]
    npts = points.shape[0]
    nbad = 0
    first = npts
    for p in prange(npts):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        norm = _point_norm(code, width, px, py, pz, nx, ny, nz, perx, pery, perz, mask, use_mask, mode)
        if norm == 0.0:
            nbad += 1
            first = min(first, p)
        ix, wx = _axis_weights(code, width, px)
        iy, wy = _axis_weights(code, width, py)
        iz, wz = _axis_weights(code, width, pz)
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        if (not use_mask and ix >= 0 and ix + width <= nx and iy >= 0 and iy + width <= ny
                and iz >= 0 and iz + width <= nz):
            # support inside the array: no wrapping, no mask, norm = 1
            for a in range(width):
                for b in range(width):
                    wab = wx[a] * wy[b]
                    for c in range(width):
                        w = wab * wz[c]
                        s0 += w * u[0, ix + a, iy + b, iz + c]
                        s1 += w * u[1, ix + a, iy + b, iz + c]
                        s2 += w * u[2, ix + a, iy + b, iz + c]
            out[p, 0] = s0
            out[p, 1] = s1
            out[p, 2] = s2
            continue
        for a in range(width):
            i = _wrap(ix + a, nx, perx)
            if i < 0:
                continue
            for b in range(width):
                j = _wrap(iy + b, ny, pery)
                if j < 0:
                    continue
                wab = wx[a] * wy[b]
                for c in range(width):
                    k = _wrap(iz + c, nz, perz)
                    if k < 0:
                        continue
                    if use_mask and mask[i, j, k] == 0:
                        continue
                    w = wab * wz[c]
                    s0 += w * u[0, i, j, k]
                    if ncomp > 1:
                        s1 += w * u[1, i, j, k]
                        s2 += w * u[2, i, j, k]
        out[p, 0] = norm * s0
        if ncomp > 1:
            out[p, 1] = norm * s1
            out[p, 2] = norm * s2
    return nbad, (first if nbad > 0 else -1)


@njit(cache=True, nogil=True)
def _spread_reference(forces, points, field, code, width, perx, pery, perz, mask, use_mask, mode):
    """Spread point forces onto a vector lattice field (accumulating).

    ``f(x) += norm_p F_p phi(x - X_p) phi(y - Y_p) phi(z - Z_p)`` over the kept support
    nodes (Peskin 2002, eq. 4.7; ``norm_p`` per the boundary rule of the module), the
    transpose of :func:`_interpolate_reference`. Serial: neighbouring points share nodes.
    Returns the number of points with no kept support node and the first of them. The
    reference implementation (see :func:`_interpolate_reference`).
    """
    ncomp = field.shape[0]
    nx, ny, nz = field.shape[1], field.shape[2], field.shape[3]
    nbad = 0
    first = -1
    for p in range(points.shape[0]):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        norm = _point_norm(code, width, px, py, pz, nx, ny, nz, perx, pery, perz, mask, use_mask, mode)
        if norm == 0.0:
            nbad += 1
            if first < 0:
                first = p
            continue
        ix, wx = _axis_weights(code, width, px)
        iy, wy = _axis_weights(code, width, py)
        iz, wz = _axis_weights(code, width, pz)
        f0 = norm * forces[p, 0]
        f1 = 0.0
        f2 = 0.0
        if ncomp > 1:
            f1 = norm * forces[p, 1]
            f2 = norm * forces[p, 2]
        if (not use_mask and ix >= 0 and ix + width <= nx and iy >= 0 and iy + width <= ny
                and iz >= 0 and iz + width <= nz):
            for a in range(width):
                for b in range(width):
                    wab = wx[a] * wy[b]
                    for c in range(width):
                        w = wab * wz[c]
                        field[0, ix + a, iy + b, iz + c] += w * f0
                        field[1, ix + a, iy + b, iz + c] += w * f1
                        field[2, ix + a, iy + b, iz + c] += w * f2
            continue
        for a in range(width):
            i = _wrap(ix + a, nx, perx)
            if i < 0:
                continue
            for b in range(width):
                j = _wrap(iy + b, ny, pery)
                if j < 0:
                    continue
                wab = wx[a] * wy[b]
                for c in range(width):
                    k = _wrap(iz + c, nz, perz)
                    if k < 0:
                        continue
                    if use_mask and mask[i, j, k] == 0:
                        continue
                    w = wab * wz[c]
                    field[0, i, j, k] += w * f0
                    if ncomp > 1:
                        field[1, i, j, k] += w * f1
                        field[2, i, j, k] += w * f2
    return nbad, first


_NO_MASK = np.ones((1, 1, 1), dtype=np.uint8)


# ---------------------------------------------------------------------------------------
# Precomputed support (the fast path): weights once per point set, reused by both operators
#
# Layout and threads. :meth:`Support.update` sorts the points by their x slab (and y node
# inside it, for cache reuse) and stores the support of point ``order[q]`` in row ``q`` of
# ``i0``, ``w``, ``norm`` and ``inside``. The three per-step kernels share one partition of
# the slabs among the threads (:func:`_thread_slabs`: per colour, contiguous slab runs of
# about equal point counts), so a thread reads back the rows it wrote and the lattice rows
# it touched in the previous call. Measured at 4098 points on two cores: update +
# interpolate + spread in sequence took 0.16 ms more than the three parts run alone when the
# support was written by one thread (serial update, rows by point) and read by both; with
# the shared partition, 0.04 ms more.
#
# Vector code. The kernels index the lattice with unsigned integers (no negative-index
# wrap-around code, so the z offsets of a support row are seen as consecutive). The
# interpolation allows the compiler to reassociate its sums and to contract a * b + c into
# fused multiply-adds (``fastmath={"reassoc", "contract"}``, nothing else: no NaN/Inf
# assumptions); with the z offset outermost, LLVM's loop vectoriser then turns the four
# contiguous z nodes of every support row into one 4-wide load and FMA. The spreading
# updates each row with one 4-wide load, FMA and store (:func:`_row_axpy4`). Results differ
# from the reference kernels by round-off only and do not depend on the number of threads
# (each point's sum is formed by one thread in a fixed order; the spreading visits every
# node in a fixed order, see :func:`_spread_pre`).

_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True)
def _first_node(x, width):
    """First support node ``ceil(x - width / 2)`` of a coordinate (the one formula used for
    the weights and for the slab a point is sorted into)."""
    return int(np.ceil(x - 0.5 * width))


@njit(cache=True, nogil=True)
def _axis_weights_closed(code, width, x):
    """First support index ``i0 = ceil(x - width / 2)`` and the weights
    ``phi(x - i0 - a)``, ``a = 0 .. width-1``, along one axis, in closed form.

    With ``r = x - i0 - 1`` the kernels need one square root (or one sine and cosine) per
    axis instead of one per weight:

    * peskin4 (Peskin 2002 eq. 6.25), ``r`` in ``(0, 1]``, ``q = sqrt(1 + 4 r - 4 r^2)``:
      ``((3 - 2r - q), (3 - 2r + q), (1 + 2r + q), (1 + 2r - q)) / 8``;
    * cosine4 (eq. 6.27): ``(1 - sin(pi r / 2), 1 + cos(pi r / 2), 1 + sin(pi r / 2),
      1 - cos(pi r / 2)) / 4``;
    * roma3, ``r`` in ``(-1/2, 1/2]``, ``q = sqrt(1 - 3 r^2)``:
      ``((2 - 3r - q) / 6, (1 + q) / 3, (2 + 3r - q) / 6)``;
    * linear2, ``d = x - i0`` in ``(0, 1]``: ``(1 - d, d)``.

    These are the branches of :func:`_phi` evaluated at the support offsets (equal to them
    to round-off; each set sums to one). Returned as a 4-tuple (unused entries zero).
    """
    i0 = _first_node(x, width)
    d = x - i0
    if code == 1:
        r = d - 1.0
        q = np.sqrt(1.0 + 4.0 * r * (1.0 - r))
        return i0, (0.125 * (3.0 - 2.0 * r - q), 0.125 * (3.0 - 2.0 * r + q),
                    0.125 * (1.0 + 2.0 * r + q), 0.125 * (1.0 + 2.0 * r - q))
    if code == 0:
        r = d - 1.0
        s = np.sin(0.5 * np.pi * r)
        c = np.cos(0.5 * np.pi * r)
        return i0, (0.25 * (1.0 - s), 0.25 * (1.0 + c), 0.25 * (1.0 + s), 0.25 * (1.0 - c))
    if code == 2:
        r = d - 1.0
        q = np.sqrt(max(1.0 - 3.0 * r * r, 0.0))
        return i0, ((2.0 - 3.0 * r - q) / 6.0, (1.0 + q) / 3.0, (2.0 + 3.0 * r - q) / 6.0, 0.0)
    return i0, (1.0 - d, d, 0.0, 0.0)


@njit(cache=True, nogil=True)
def _box_inside(ix, iy, iz, width, nx, ny, nz, mask, use_mask):
    """Whether the ``width^3`` support box at ``(ix, iy, iz)`` lies inside the array and,
    with a mask, on usable nodes only (then no weight is lost: ``norm = 1``)."""
    if ix < 0 or ix + width > nx or iy < 0 or iy + width > ny or iz < 0 or iz + width > nz:
        return False
    if use_mask:
        for a in range(width):
            for b in range(width):
                for c in range(width):
                    if mask[ix + a, iy + b, iz + c] == 0:
                        return False
    return True


@njit(cache=True, nogil=True, parallel=True)
def _full_boxes(mask, width, full):
    """``full[i, j, k] = 1`` where the ``width^3`` box of nodes from ``(i, j, k)`` lies in the
    array with every node usable (``mask`` nonzero), else 0: a minimum filter, one axis
    after the other (x from ``mask``, then y and z in place, ascending)."""
    nx, ny, nz = mask.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                v = 1 if i + width <= nx else 0
                a = 0
                while v and a < width:
                    if mask[i + a, j, k] == 0:
                        v = 0
                    a += 1
                full[i, j, k] = v
        for j in range(ny):
            for k in range(nz):
                v = full[i, j, k] if j + width <= ny else 0
                for b in range(1, width):
                    if v and full[i, j + b, k] == 0:
                        v = 0
                full[i, j, k] = v
        for j in range(ny):
            for k in range(nz):
                v = full[i, j, k] if k + width <= nz else 0
                for c in range(1, width):
                    if v and full[i, j, k + c] == 0:
                        v = 0
                full[i, j, k] = v


@njit(cache=True, nogil=True)
def _norm_from_weights(w, q, ix, iy, iz, width, nx, ny, nz, perx, pery, perz, mask, use_mask, mode):
    """Boundary-rule factor of support row ``q`` from its stored weights (the rule of
    :func:`_point_norm`): 1 when no support node is lost, else ``1 / sum(kept weights)``
    (renormalize) or 1 (truncate); 0 when no weight is kept."""
    full = True
    s = 0.0
    for a in range(width):
        i = _wrap(ix + a, nx, perx)
        for b in range(width):
            j = _wrap(iy + b, ny, pery)
            for c in range(width):
                k = _wrap(iz + c, nz, perz)
                if i < 0 or j < 0 or k < 0 or (use_mask and mask[i, j, k] == 0):
                    full = False
                    continue
                s += w[q, 0, a] * w[q, 1, b] * w[q, 2, c]
    if full:
        return 1.0
    if s <= 0.0:
        return 0.0
    if mode == 0:
        return 1.0 / s
    return 1.0


@njit(cache=True, nogil=True)
def _support_keys(points, width, nx, ny, perx, pery, yb, nyb, key):
    """Sort key of every point, ``key[p] = kx * nyb + ky // yb``, with ``kx`` the node
    ``_first_node(X_p) + width // 2`` along x (wrapped on a periodic axis, clamped into
    ``0 .. nx-1`` otherwise) and ``ky`` likewise along y."""
    h = width // 2
    if perx or pery or yb != 1:
        for p in range(points.shape[0]):
            kx = _first_node(points[p, 0], width) + h
            kx = kx % nx if perx else min(max(kx, 0), nx - 1)
            ky = _first_node(points[p, 1], width) + h
            ky = ky % ny if pery else min(max(ky, 0), ny - 1)
            key[p] = kx * nyb + ky // yb
    else:  # bounded x and y, full y resolution: no integer division (vectorised)
        for p in range(points.shape[0]):
            kx = min(max(_first_node(points[p, 0], width) + h, 0), nx - 1)
            ky = min(max(_first_node(points[p, 1], width) + h, 0), ny - 1)
            key[p] = kx * nyb + ky


@njit(cache=True, nogil=True)
def _sort_points(key, cnt, per_slab, points, order, start, xs):
    """Counting sort of the points by ``(key, index)``, ``O(N + buckets)``: neighbouring
    points follow one another (fewer cache misses), and ``order[start[s]:start[s + 1]]``
    are the points of x slab ``s`` (keys ``s * per_slab ..``; the last slab takes the
    remainder); ``xs[q] = points[order[q]]``. The order depends on the points only (not on
    the thread count)."""
    n = key.shape[0]
    nb = cnt.shape[0] - 1
    nslab = start.shape[0] - 1
    for j in range(nb + 1):
        cnt[j] = 0
    for p in range(n):
        cnt[key[p] + 1] += 1
    for j in range(nb):
        cnt[j + 1] += cnt[j]
    for s in range(nslab):
        start[s] = cnt[s * per_slab]
    start[nslab] = n
    for p in range(n):
        j = key[p]
        q = cnt[j]
        order[q] = p
        xs[q, 0] = points[p, 0]
        xs[q, 1] = points[p, 1]
        xs[q, 2] = points[p, 2]
        cnt[j] = q + 1


@njit(cache=True, nogil=True)
def _thread_slabs(start, ncolour, col, k, nthreads):
    """The slabs of colour ``col`` that thread ``k`` of ``nthreads`` takes:
    ``range(s0, s1, step)``. Colour 0 (1) holds the even (odd) slabs, colour 2 the last slab
    of an odd count on a periodic axis (then not in colour 0). A slab of ``c`` points goes to
    thread ``min(nthreads - 1, nthreads * (before + c / 2) // total)`` (``before``: points
    of the colour in the slabs below it; its middle point decides), so each thread gets one
    contiguous run with about ``total / nthreads`` points. Which thread computes what never
    changes the results."""
    nslab = start.shape[0] - 1
    if col == 2:
        lo, hi, step = nslab - 1, nslab, 1
    else:
        lo, hi, step = col, (nslab - 1 if ncolour == 3 else nslab), 2
    total = 0
    for s in range(lo, hi, step):
        total += start[s + 1] - start[s]
    s0 = hi
    s1 = hi
    before = 0
    for s in range(lo, hi, step):
        c = start[s + 1] - start[s]
        if c > 0:
            owner = min(nthreads - 1, (nthreads * (2 * before + c)) // (2 * total))
            if owner == k:
                if s0 == hi:
                    s0 = s
                s1 = s + 1
            elif owner > k:
                break
        before += c
    return s0, s1, step


@njit(cache=True, nogil=True)
def _fill_weights(xs, code, width, lo, hi, i0, w):
    """``i0[q]`` and ``w[q]`` (:func:`_axis_weights_closed`) of the sorted points ``xs[q]``,
    ``lo <= q < hi``: one loop over their ``3 (hi - lo)`` coordinates (flat views of the
    C-contiguous arrays, indices from 0 so that no negative-index code remains), with the
    kernel fixed in the peskin4 branch, so that it is vectorised."""
    xf = xs.reshape(-1)[3 * lo:3 * hi]
    wf = w.reshape(-1)[12 * lo:12 * hi]
    i0f = i0.reshape(-1)[3 * lo:3 * hi]
    if code == 1:
        for m in range(xf.shape[0]):
            i, ws = _axis_weights_closed(1, 4, xf[m])
            i0f[m] = i
            wf[4 * m] = ws[0]
            wf[4 * m + 1] = ws[1]
            wf[4 * m + 2] = ws[2]
            wf[4 * m + 3] = ws[3]
    else:
        for m in range(xf.shape[0]):
            i, ws = _axis_weights_closed(code, width, xf[m])
            i0f[m] = i
            wf[4 * m] = ws[0]
            wf[4 * m + 1] = ws[1]
            wf[4 * m + 2] = ws[2]
            wf[4 * m + 3] = ws[3]


@njit(cache=True, nogil=True, parallel=True)
def _support_fill(xs, code, width, nx, ny, nz, perx, pery, perz, mask, use_mask, full, use_full,
                  mode, order, start, ncolour, nthreads, i0, w, norm, inside):
    """Support row ``q`` of point ``p = order[q]`` (at ``xs[q]``): first node ``i0[q, a] =
    ceil(X_pa - width/2)`` and weights ``w[q, a, b] = phi(X_pa - i0[q, a] - b)`` per axis
    (the tensor factors of Peskin 2002 eq. 5.1, :func:`_axis_weights_closed`), ``inside[q]``
    (support box inside the array on usable nodes: no wrapping, ``norm = 1``; with
    ``use_full`` the mask test is one look-up in ``full``, :func:`_full_boxes`) and the
    boundary-rule factor ``norm[q]`` (:func:`_norm_from_weights`, 0 when no node is kept).
    Parallel with the slab partition of :func:`_thread_slabs` (``nthreads``: numba's
    current thread count). Returns the number of points with no kept node and the
    smallest such ``p`` (-1 when none)."""
    npts = xs.shape[0]
    nbad = 0
    first = npts
    for t in prange(nthreads):
        for col in range(ncolour):
            s0, s1, step = _thread_slabs(start, ncolour, col, t, nthreads)
            for s in range(s0, s1, step):
                _fill_weights(xs, code, width, start[s], start[s + 1], i0, w)
                for q in range(start[s], start[s + 1]):
                    p = order[q]
                    ix, iy, iz = i0[q, 0], i0[q, 1], i0[q, 2]
                    ins = ix >= 0 and ix + width <= nx and iy >= 0 and iy + width <= ny \
                        and iz >= 0 and iz + width <= nz
                    if ins and use_mask:
                        if use_full:
                            ins = full[ix, iy, iz] != 0
                        else:
                            ins = _box_inside(ix, iy, iz, width, nx, ny, nz, mask, use_mask)
                    inside[q] = ins
                    nm = 1.0
                    if not ins:
                        nm = _norm_from_weights(w, q, ix, iy, iz, width, nx, ny, nz, perx, pery,
                                                perz, mask, use_mask, mode)
                        if nm == 0.0:
                            nbad += 1
                            first = min(first, p)
                    norm[q] = nm
    return nbad, (first if nbad > 0 else -1)


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _interpolate_box(u, q, i0, w, width):
    """``sum_abc w[q,0,a] w[q,1,b] w[q,2,c] u(i0 + (a, b, c))`` (Peskin 2002 eq. 4.8) for a
    support box inside the array: z offset ``c`` outermost, so that the ``c`` loop (the
    contiguous nodes of a row) is vectorised (the sums reassociated, ``_FAST``). Inlined
    (numba IR), so a literal ``width`` gives constant trip counts."""
    ux = np.uint64(i0[q, 0])
    uy = np.uint64(i0[q, 1])
    uz = np.uint64(i0[q, 2])
    c0 = np.uint64(0)
    c1 = np.uint64(1)
    c2 = np.uint64(2)
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for c in range(width):
        k = uz + np.uint64(c)
        wc = w[q, 2, c]
        for a in range(width):
            i = ux + np.uint64(a)
            wac = wc * w[q, 0, a]
            for b in range(width):
                j = uy + np.uint64(b)
                wt = wac * w[q, 1, b]
                s0 += wt * u[c0, i, j, k]
                s1 += wt * u[c1, i, j, k]
                s2 += wt * u[c2, i, j, k]
    return s0, s1, s2


@njit(cache=True, nogil=True, parallel=True, fastmath=_FAST)
def _interpolate_pre(u, out, i0, w, norm, inside, width, perx, pery, perz, mask, use_mask, order,
                     start, ncolour, nthreads):
    """``U_p = norm_p sum_abc w[q,0,a] w[q,1,b] w[q,2,c] u(i0[q] + (a, b, c))`` over the kept
    support nodes, ``p = order[q]`` (Peskin 2002 eq. 4.8) with the support rows of
    :func:`_support_fill`; parallel with the same slab partition (:func:`_thread_slabs`).
    Support inside the array: :func:`_interpolate_box`; near edges, wrapped or masked: the
    general loop."""
    nx, ny, nz = u.shape[1], u.shape[2], u.shape[3]
    for t in prange(nthreads):
        for col in range(ncolour):
            s0_, s1_, step = _thread_slabs(start, ncolour, col, t, nthreads)
            for s in range(s0_, s1_, step):
                for q in range(start[s], start[s + 1]):
                    p = order[q]
                    if inside[q]:
                        if width == 4:
                            s0, s1, s2 = _interpolate_box(u, q, i0, w, 4)
                        elif width == 3:
                            s0, s1, s2 = _interpolate_box(u, q, i0, w, 3)
                        elif width == 2:
                            s0, s1, s2 = _interpolate_box(u, q, i0, w, 2)
                        else:
                            s0, s1, s2 = _interpolate_box(u, q, i0, w, width)
                        out[p, 0] = s0
                        out[p, 1] = s1
                        out[p, 2] = s2
                        continue
                    ix, iy, iz = i0[q, 0], i0[q, 1], i0[q, 2]
                    s0 = 0.0
                    s1 = 0.0
                    s2 = 0.0
                    for a in range(width):
                        i = _wrap(ix + a, nx, perx)
                        if i < 0:
                            continue
                        for b in range(width):
                            j = _wrap(iy + b, ny, pery)
                            if j < 0:
                                continue
                            wab = w[q, 0, a] * w[q, 1, b]
                            for c in range(width):
                                k = _wrap(iz + c, nz, perz)
                                if k < 0:
                                    continue
                                if use_mask and mask[i, j, k] == 0:
                                    continue
                                wt = wab * w[q, 2, c]
                                s0 += wt * u[0, i, j, k]
                                s1 += wt * u[1, i, j, k]
                                s2 += wt * u[2, i, j, k]
                    nm = norm[q]
                    out[p, 0] = nm * s0
                    out[p, 1] = nm * s1
                    out[p, 2] = nm * s2


@intrinsic
def _row_axpy4(typingctx, a, i, g, z, j):
    """``a.flat[i + c] += g * z.flat[j + c]`` for ``c = 0 .. 3`` as four-wide vector
    operations: one load, one fused multiply-add (``llvm.fmuladd``, in float64) and one
    store, with the rounding of the scalar ``a[...] += g * z[...]`` (contracted).

    A spreading row (four contiguous z nodes of one component) then costs 3 vector
    instructions instead of 12 scalar ones: numba leaves LLVM's superword-level vectoriser
    off, and the four-iteration z loop is unrolled before the loop vectoriser sees it, so
    these updates would stay scalar. No bounds check: the caller keeps ``i + 3`` and
    ``j + 3`` inside the (C-contiguous) arrays. ``a``: float32 or float64 (computed in
    float64); ``z``: float64.
    """
    if not (isinstance(a, types.Array) and a.layout == "C" and isinstance(a.dtype, types.Float)
            and isinstance(z, types.Array) and z.layout == "C" and z.dtype == types.float64):
        return None
    sig = types.void(a, types.uint64, types.float64, z, types.uint64)

    def codegen(context, builder, signature, args):
        av, iv, gv, zv, jv = args
        aa = context.make_array(signature.args[0])(context, builder, av)
        za = context.make_array(signature.args[3])(context, builder, zv)
        dbl = ir.DoubleType()
        v4d = ir.VectorType(dbl, 4)
        elt = context.get_value_type(signature.args[0].dtype)
        v4a = ir.VectorType(elt, 4)
        align = context.get_abi_sizeof(elt)
        pa = builder.bitcast(builder.gep(aa.data, [iv]), v4a.as_pointer())
        pz = builder.bitcast(builder.gep(za.data, [jv]), v4d.as_pointer())
        x = builder.load(pa, align=align)
        if elt != dbl:
            x = builder.fpext(x, v4d)
        wz = builder.load(pz, align=8)
        splat = ir.Constant(v4d, ir.Undefined)
        for c in range(4):
            splat = builder.insert_element(splat, gv, ir.Constant(ir.IntType(32), c))
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4d, [v4d, v4d, v4d]),
                                             "llvm.fmuladd.v4f64")
        r = builder.call(fma, [splat, wz, x])
        if elt != dbl:
            r = builder.fptrunc(r, v4a)
        builder.store(r, pa, align=align)
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True)
def _spread_box4(forces, field, p, q, i0, w, nm):
    """``f(x) += norm_p F_p w[q,0,a] w[q,1,b] w[q,2,c]`` (Peskin 2002 eq. 4.7) for point
    ``p`` (support row ``q``) of width 4 whose support box lies inside the array: one
    four-wide update (:func:`_row_axpy4`) per z row, rows in x then y order."""
    ny, nz = field.shape[2], field.shape[3]
    nyz = np.uint64(ny * nz)
    ncell = np.uint64(field.shape[1]) * nyz
    zs = np.uint64(nz)
    jz = np.uint64((3 * q + 2) * 4)  # w[q, 2, 0] in w.flat
    f0 = nm * forces[p, 0]
    f1 = nm * forces[p, 1]
    f2 = nm * forces[p, 2]
    base = np.uint64(i0[q, 0]) * nyz + np.uint64(i0[q, 1]) * zs + np.uint64(i0[q, 2])
    for a in range(4):
        wa = w[q, 0, a]
        for b in range(4):
            o = base + np.uint64(a) * nyz + np.uint64(b) * zs
            wab = wa * w[q, 1, b]
            _row_axpy4(field, o, wab * f0, w, jz)
            _row_axpy4(field, o + ncell, wab * f1, w, jz)
            _row_axpy4(field, o + ncell + ncell, wab * f2, w, jz)


@njit(cache=True, nogil=True, fastmath={"contract"}, inline="always")
def _spread_box(forces, field, p, q, i0, w, nm, width):
    """``f(x) += norm_p F_p w[q,0,a] w[q,1,b] w[q,2,c]`` (Peskin 2002 eq. 4.7) for point
    ``p`` (support row ``q``) whose support box lies inside the array, node by node (x, y,
    then z innermost; a * b + c contracted to an FMA). Inlined (numba IR), so a literal
    ``width`` gives constant trip counts."""
    f0 = nm * forces[p, 0]
    f1 = nm * forces[p, 1]
    f2 = nm * forces[p, 2]
    c0 = np.uint64(0)
    c1 = np.uint64(1)
    c2 = np.uint64(2)
    ux = np.uint64(i0[q, 0])
    uy = np.uint64(i0[q, 1])
    uz = np.uint64(i0[q, 2])
    for a in range(width):
        i = ux + np.uint64(a)
        wa = w[q, 0, a]
        for b in range(width):
            j = uy + np.uint64(b)
            wab = wa * w[q, 1, b]
            for c in range(width):
                k = uz + np.uint64(c)
                wt = wab * w[q, 2, c]
                field[c0, i, j, k] += wt * f0
                field[c1, i, j, k] += wt * f1
                field[c2, i, j, k] += wt * f2


@njit(cache=True, nogil=True, fastmath={"contract"})
def _spread_one(forces, field, p, q, i0, w, norm, width, perx, pery, perz, mask, use_mask):
    """``f(x) += norm_p F_p w[q,0,a] w[q,1,b] w[q,2,c]`` over the kept support nodes for
    point ``p`` (support row ``q``; Peskin 2002 eq. 4.7, the transpose of the general loop
    of :func:`_interpolate_pre`), node by node in a fixed order (x, y, then z innermost):
    near edges, wrapped or masked."""
    nx, ny, nz = field.shape[1], field.shape[2], field.shape[3]
    nm = norm[q]
    if nm == 0.0:
        return
    f0 = nm * forces[p, 0]
    f1 = nm * forces[p, 1]
    f2 = nm * forces[p, 2]
    ix, iy, iz = i0[q, 0], i0[q, 1], i0[q, 2]
    for a in range(width):
        i = _wrap(ix + a, nx, perx)
        if i < 0:
            continue
        for b in range(width):
            j = _wrap(iy + b, ny, pery)
            if j < 0:
                continue
            wab = w[q, 0, a] * w[q, 1, b]
            for c in range(width):
                k = _wrap(iz + c, nz, perz)
                if k < 0:
                    continue
                if use_mask and mask[i, j, k] == 0:
                    continue
                wt = wab * w[q, 2, c]
                field[0, i, j, k] += wt * f0
                field[1, i, j, k] += wt * f1
                field[2, i, j, k] += wt * f2


@njit(cache=True, nogil=True, parallel=True)
def _spread_pre(forces, field, i0, w, norm, inside, width, perx, pery, perz, mask, use_mask,
                order, start, ncolour, nthreads):
    """Spread (Peskin 2002 eq. 4.7) with the support rows of :func:`_support_fill`, in
    parallel by colouring: the points are binned in x slabs at least ``width`` nodes wide
    (:func:`_sort_points`), so slabs two apart never touch the same node; colour c runs the
    slabs ``s % 2 == c`` (colour 2: the last slab of an odd count on a periodic axis) in
    parallel (the partition of :func:`_thread_slabs`), each slab's points serially in their
    sorted order. Every node therefore receives its contributions in the same order
    whatever the thread count (deterministic; the order differs from the serial reference
    only by round-off)."""
    for col in range(ncolour):
        for t in prange(nthreads):
            s0, s1, step = _thread_slabs(start, ncolour, col, t, nthreads)
            for s in range(s0, s1, step):
                for q in range(start[s], start[s + 1]):
                    p = order[q]
                    if not inside[q]:
                        _spread_one(forces, field, p, q, i0, w, norm, width, perx, pery, perz,
                                    mask, use_mask)
                    elif width == 4:
                        _spread_box4(forces, field, p, q, i0, w, norm[q])
                    elif width == 3:
                        _spread_box(forces, field, p, q, i0, w, norm[q], 3)
                    elif width == 2:
                        _spread_box(forces, field, p, q, i0, w, norm[q], 2)
                    else:
                        _spread_box(forces, field, p, q, i0, w, norm[q], width)


class Support:
    """The support nodes and weights of a point set, computed once and shared by
    :meth:`interpolate` and :meth:`spread` (Peskin 2002 eqs. 4.7-4.8, 5.1).

    In a coupled step the membrane points do not move between spreading the forces and
    interpolating the new velocity, so one :meth:`update` per step serves both. Buffers
    are kept between updates with the same point count (no allocation per step; with a
    mask, the second update builds a look-up table of usable support boxes once,
    :func:`_full_boxes`, a byte per lattice node).

    After :meth:`update`, row ``q`` of ``i0`` (first support node per axis), ``w``
    (weights per axis), ``norm`` (boundary-rule factor) and ``inside`` (support box inside
    the array on usable nodes) belongs to point ``order[q]``: the points sorted by x slab,
    then y node (``start``: the slab boundaries in ``order``).

    Parameters
    ----------
    kernel : str
        Delta kernel name in :data:`KERNELS`.
    periodic : tuple of 3 bool
        Periodicity of each axis.
    mask : ndarray of bool (nx, ny, nz), optional
        Usable nodes (module docstring).
    boundary : {"renormalize", "truncate"}
        Rule for weights lost at bounded edges / masked nodes.
    """

    def __init__(self, kernel="peskin4", periodic=(True, True, True), mask=None, boundary="renormalize"):
        self.kernel = _kernel(kernel)
        try:
            self.mode = _BOUNDARY[boundary]
        except KeyError:
            raise ValueError(
                f"unknown boundary rule {boundary!r}; known: {', '.join(_BOUNDARY)}"
            ) from None
        per = tuple(bool(p) for p in periodic)
        if len(per) != 3:
            raise ValueError("periodic must give three flags (x, y, z)")
        self.periodic = per
        if mask is None:
            self._fluid, self._use = _NO_MASK, False
        else:
            self._fluid, self._use = np.ascontiguousarray(np.asarray(mask), dtype=np.uint8), True
        self._full = None  # usable-support-box flags (:func:`_full_boxes`), from the 2nd update on
        self._updates = 0
        self.shape = None
        self.points = None
        self._n = -1

    def _alloc(self, n, nslab, nbucket):
        if n != self._n:
            self.i0 = np.empty((n, 3), np.int64)
            self.w = np.zeros((n, 3, 4))
            self.norm = np.empty(n)
            self.inside = np.empty(n, np.bool_)
            self._key = np.empty(n, np.int64)
            self.order = np.empty(n, np.int64)
            self._xs = np.empty((n, 3))
            self._n = n
        if getattr(self, "start", None) is None or self.start.shape[0] != nslab + 1:
            self.start = np.empty(nslab + 1, np.int64)
        if getattr(self, "_cnt", None) is None or self._cnt.shape[0] != nbucket + 1:
            self._cnt = np.empty(nbucket + 1, np.int64)

    def update(self, points, shape, what="support"):
        """Compute the support of ``points`` (N, 3) on a lattice of ``shape``.

        Raises
        ------
        ValueError
            Wrong shapes, or a point with no usable support node (named).
        """
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {points.shape}")
        if points.dtype != np.float64 or not points.flags.c_contiguous:
            points = np.ascontiguousarray(points, dtype=np.float64)
        shape = tuple(int(n) for n in shape)
        if self._use and self._fluid.shape != shape:
            raise ValueError(f"mask shape {self._fluid.shape} differs from the lattice {shape}")
        k = self.kernel
        n = points.shape[0]
        nx, ny = shape[0], shape[1]
        nslab = max(1, nx // k.width)
        # sort key (x node, y node // yb): yb = 1 unless the nx * ny buckets would outnumber
        # the points by far (then y is coarsened, down to x alone)
        yb = min(ny, max(1, -(-(nx * ny) // max(8 * n, 4096))))
        nyb = -(-ny // yb)
        self._alloc(n, nslab, nx * nyb)
        per = self.periodic
        _support_keys(points, k.width, nx, ny, per[0], per[1], yb, nyb, self._key)
        _sort_points(self._key, self._cnt, (nx // nslab) * nyb, points, self.order, self.start, self._xs)
        if nslab < 3:
            self.ncolour = 1  # one or two slabs (that may touch through a periodic wrap): serial
        elif per[0] and nslab % 2:
            self.ncolour = 3
        else:
            self.ncolour = 2
        if self.ncolour == 1:
            self.start[1:] = n
        if self._use and self._full is None and self._updates > 0:
            # reused (a coupled run): one look-up per point instead of width^3 from now on
            self._full = np.empty(shape, np.uint8)
            _full_boxes(self._fluid, k.width, self._full)
        self._updates += 1
        full = _NO_MASK if self._full is None else self._full
        nbad, first = _support_fill(self._xs, k.code, k.width, shape[0], shape[1], shape[2], per[0], per[1],
                                    per[2], self._fluid, self._use, full, self._full is not None, self.mode,
                                    self.order, self.start, self.ncolour, get_num_threads(), self.i0,
                                    self.w, self.norm, self.inside)
        _check_bad(nbad, first, points, what)
        self.shape = shape
        self.points = points
        return self

    def _check_field(self, a, name):
        if a.ndim != 4 or a.shape[0] != 3:
            raise ValueError(f"{name} must have shape (3, nx, ny, nz), got {a.shape}")
        if self.shape is None:
            raise ValueError("Support: call update(points, shape) first")
        if tuple(a.shape[1:]) != self.shape:
            raise ValueError(f"{name} shape {a.shape[1:]} differs from the support's lattice {self.shape}")

    def interpolate(self, u, out=None):
        """``U(X_p) = sum_x u(x) delta_h(x - X_p)`` at the points of the last :meth:`update`.

        Parameters
        ----------
        u : ndarray (3, nx, ny, nz)
        out : ndarray (N, 3) float64, optional

        Returns
        -------
        ndarray (N, 3)
        """
        self._check_field(u, "u")
        n = self._n
        if out is None:
            out = np.empty((n, 3), dtype=np.float64)
        elif out.shape != (n, 3) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError("out must be a C-contiguous float64 array of shape (N, 3)")
        per = self.periodic
        _interpolate_pre(u, out, self.i0, self.w, self.norm, self.inside, self.kernel.width,
                         per[0], per[1], per[2], self._fluid, self._use, self.order, self.start,
                         self.ncolour, get_num_threads())
        return out

    def spread(self, forces, field):
        """``f(x) += sum_p F_p delta_h(x - X_p)`` at the points of the last :meth:`update`
        (adds to ``field``; parallel by colouring, deterministic). A ``field`` that is not a
        C-contiguous float64 or float32 array is spread through a contiguous float64 copy
        (which allocates).

        Parameters
        ----------
        forces : ndarray (N, 3)
        field : ndarray (3, nx, ny, nz)

        Returns
        -------
        ndarray
            ``field``.
        """
        self._check_field(field, "field")
        forces = np.asarray(forces)
        if forces.shape != (self._n, 3):
            raise ValueError(f"forces shape {forces.shape} differs from points {(self._n, 3)}")
        if forces.dtype != np.float64 or not forces.flags.c_contiguous:
            forces = np.ascontiguousarray(forces, dtype=np.float64)
        per = self.periodic
        target = field
        if not field.flags.c_contiguous or field.dtype not in (np.float64, np.float32):
            target = np.ascontiguousarray(field, dtype=np.float64)  # rare: a copy (allocates)
        _spread_pre(forces, target, self.i0, self.w, self.norm, self.inside, self.kernel.width,
                    per[0], per[1], per[2], self._fluid, self._use, self.order, self.start, self.ncolour,
                    get_num_threads())
        if target is not field:
            field[...] = target
        return field


def _check_bad(nbad, first, points, what):
    if nbad:
        raise ValueError(
            f"{what}: point {first} at {tuple(float(c) for c in points[first])} has no "
            f"support node inside the lattice (or all masked); {nbad} such point(s)"
        )


def interpolate(
    u: np.ndarray,
    points: np.ndarray,
    kernel: str = "peskin4",
    periodic=(True, True, True),
    out: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    boundary: str = "renormalize",
) -> np.ndarray:
    """Interpolate a vector lattice field at arbitrary points.

    ``U(X_p) = sum_x u(x) delta_h(x - X_p)`` (Peskin 2002, eq. 4.8).

    Parameters
    ----------
    u : ndarray, shape (3, nx, ny, nz)
        Lattice vector field (e.g. the flow velocity), float64 or float32.
    points : ndarray, shape (N, 3)
        Point positions in lattice coordinates (node ``(i, j, k)`` sits at ``(i, j, k)``).
    kernel : str
        Delta kernel name in :data:`KERNELS`.
    periodic : tuple of 3 bool
        Periodicity of each axis; bounded axes follow ``boundary``.
    out : ndarray, shape (N, 3), float64, optional
        Where to write the result (no allocation when given).
    mask : ndarray of bool, shape (nx, ny, nz), optional
        Nodes that may be used (True); excluded nodes (e.g. solid) are treated like nodes
        outside a bounded axis.
    boundary : {"renormalize", "truncate"}
        Rule for support weights lost outside a bounded axis or on masked nodes (module
        docstring).

    Returns
    -------
    ndarray, shape (N, 3)
        The interpolated vectors (``out`` when given).

    Raises
    ------
    ValueError
        Unknown kernel or rule, wrong shapes, or a point with no usable support node.
    """
    if u.ndim != 4 or u.shape[0] != 3:
        raise ValueError(f"u must have shape (3, nx, ny, nz), got {u.shape}")
    sup = Support(kernel, periodic, mask, boundary)
    if mask is not None and np.shape(mask) != tuple(u.shape[1:]):
        raise ValueError(f"mask shape {np.shape(mask)} differs from the lattice {tuple(u.shape[1:])}")
    sup.update(points, u.shape[1:], "interpolate")
    return sup.interpolate(u, out)


def spread(
    forces: np.ndarray,
    points: np.ndarray,
    field: np.ndarray,
    kernel: str = "peskin4",
    periodic=(True, True, True),
    mask: np.ndarray | None = None,
    boundary: str = "renormalize",
) -> np.ndarray:
    """Spread point forces onto a lattice force field, adding to what it holds.

    ``f(x) += sum_p F_p delta_h(x - X_p)`` (Peskin 2002, eq. 4.7); the transpose of
    :func:`interpolate` with the same arguments.

    Parameters
    ----------
    forces : ndarray, shape (N, 3)
        Force on the fluid at each point (lattice units).
    points : ndarray, shape (N, 3)
        Point positions in lattice coordinates.
    field : ndarray, shape (3, nx, ny, nz)
        Force-density field, modified in place (zero it first for a fresh spread).
    kernel, periodic, mask, boundary
        As in :func:`interpolate`.

    Returns
    -------
    ndarray
        ``field``.

    Raises
    ------
    ValueError
        Unknown kernel or rule, wrong shapes, or a point with no usable support node
        (nothing is spread then).
    """
    if field.ndim != 4 or field.shape[0] != 3:
        raise ValueError(f"field must have shape (3, nx, ny, nz), got {field.shape}")
    sup = Support(kernel, periodic, mask, boundary)
    points = np.asarray(points)
    if np.shape(forces) != points.shape:
        raise ValueError(f"forces shape {np.shape(forces)} differs from points {points.shape}")
    sup.update(points, field.shape[1:], "spread")
    return sup.spread(forces, field)
