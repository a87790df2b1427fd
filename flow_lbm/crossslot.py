"""The cross-slot: geometry, inlet/outlet profiles and flow diagnostics.

Geometry (the reference study's, issue 3): two inlet arms along ``+-x``, two outlet arms along
``+-z``, all of square cross-section ``2l x 2l``; ``y`` runs across the depth; the origin of
the physical coordinates is the centre of the cross.

Lattice layout: ``n = resolution`` fluid nodes across every arm, the walls ``delta``
(``wall_offset``) beyond the first and last node rows, so the width is
``W = 2l = n - 1 + 2 delta``. Each arm has ``m = round(arm_length * l)`` node layers beyond
the central ``n x n`` square, so the lattice is ``(n + 2m, n, n + 2m)`` nodes and the centre
of the cross sits at node coordinates ``((nx - 1)/2, (n - 1)/2, (nz - 1)/2)``. The outermost
node layers ``x = 0, nx - 1`` are the inlets, ``z = 0, nz - 1`` the outlets (velocity
imposed with the fully developed square-duct profile of mean speed ``U``, inwards at the
inlets and outwards at the outlets, so every arm carries ``Q = U W^2``); all other walls are
found by the flow core's link builder (:func:`flow_lbm.geometry.links_from_sdf`) from the
signed distance of the union of the two bars, with exact wall fractions ``q``.

Diagnostics: the flow rate through a cross-section of each arm, the mirror symmetry about
``x = 0`` and ``z = 0``, the speed at the centre (stagnation point) and the order parameter of
the spiral-vortex bifurcation (Haward et al., Phys. Rev. E 93, 031101(R), 2016): the
vorticity about the outlet axis at the centre, ``omega_z = du_y/dx - du_x/dy``, normalised by
``U / W``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flow_lbm.boundaries import Inlet, Outlet
from flow_lbm.geometry import (BoundaryLinks, box_sdf, duct_quadrature_weights, links_from_sdf,
                               square_duct_profile, union_sdf)
from flow_lbm.ib import interpolate
from flow_lbm.units import SQUARE_DUCT_Q_COEFF

__all__ = ["CrossSlot", "crossslot", "Opening", "MAX_CELL_RE", "min_stable_resolution"]

#: Largest cell Reynolds number ``U / nu = Re / W`` (``U`` the mean inlet speed, ``nu`` the
#: lattice viscosity, ``W = n - 1 + 2 delta``) at which the coupled cross-slot (TRT with
#: Lambda = 3/16, interpolated bounce-back walls, mass-flux openings with mass levelling,
#: started from rest) stayed mirror-symmetric and finite: at the Mach limit (``U =
#: 0.0275``) 12 across held Re 50 (U/nu = 4.17) for 12000 steps, 16 across Re 68 (4.25)
#: for 10000; the symmetry error grew (4.5: 16 across Re 72, 12 across Re 55) or the run
#: blew up (4.75: 20 across Re 95 after 2500 steps; 5.0: 12 and 16 across at Re 80 at
#: 1000 / 2000; 6.0: 20 across at Re 120). At half that U, 16 across is stable at U/nu =
#: 2.5 (tau = 0.5165, which blows up at the Mach-limit U) and 4.0 (tau = 0.5103) and blows
#: up at 5.0: the bound is on U/nu, not on tau alone (docs/validation/crossslot_stability.md).
MAX_CELL_RE = 4.2


def min_stable_resolution(re: float, wall_offset: float = 0.5,
                          cell_re: float = MAX_CELL_RE) -> int:
    """Fewest nodes across at which a cross-slot at Reynolds number ``re`` keeps
    ``U / nu = Re / W <= cell_re`` (:data:`MAX_CELL_RE`), ``W = n - 1 + 2 wall_offset``."""
    return max(4, int(np.ceil(re / cell_re - 2.0 * wall_offset + 1.0 - 1e-9)))


@dataclass(frozen=True)
class Opening:
    """An inlet or outlet: a face of the lattice with a prescribed velocity profile.

    Attributes
    ----------
    name : str
        ``"inlet-x"``, ``"inlet+x"``, ``"outlet-z"``, ``"outlet+z"``.
    axis : int
        Normal axis of the face (0 = x, 2 = z).
    side : int
        ``-1``: the face at index 0; ``+1``: the face at the last index.
    nodes : ndarray, int64 (P, 3)
        The boundary nodes on the face inside the channel.
    velocity : ndarray, float64 (P, 3)
        Prescribed velocity at those nodes.
    """

    name: str
    axis: int
    side: int
    nodes: np.ndarray
    velocity: np.ndarray

    def face_velocity(self, shape) -> np.ndarray:
        """The prescribed velocity over the whole face, ``(3, n_a, n_b)`` with ``a < b`` the
        two other axes (zero outside the channel), as :class:`flow_lbm.boundaries.Inlet`
        takes it."""
        others = [a for a in range(3) if a != self.axis]
        v = np.zeros((3, shape[others[0]], shape[others[1]]))
        v[:, self.nodes[:, others[0]], self.nodes[:, others[1]]] = self.velocity.T
        return v

    def boundary(self, shape, kind: str = "velocity", density: float = 1.0):
        """The flow core's boundary object for this opening.

        ``kind="velocity"``: the fully developed profile as a mass flux,
        ``rho_b u_b = density * u_profile`` (:class:`flow_lbm.boundaries.Inlet` with
        ``reference_density``, also for the outlets): every opening then passes the same
        mass flow ``density * Q``, so the mass is conserved in steady state; the volume
        flow differs from ``Q`` by the local density deviation ``rho_b / density - 1``
        (+-0.3 % at Re = 40, 10 across). ``kind="fixed_velocity"``: the profile as the
        velocity itself (volume flow exactly ``Q`` at each opening; with it at every
        opening the mass grows without bound, ``dM/dt = Q (sum rho_inlets - sum
        rho_outlets)``). ``kind="pressure"``: :class:`flow_lbm.boundaries.Outlet` at
        ``density``.
        """
        side = "low" if self.side < 0 else "high"
        if kind == "pressure":
            return Outlet(self.axis, side, density)
        if kind == "fixed_velocity":
            return Inlet(self.axis, side, self.face_velocity(shape))
        if kind != "velocity":
            raise ValueError(f"Opening.boundary: kind must be 'velocity', 'fixed_velocity' or "
                             f"'pressure', got {kind!r}")
        return Inlet(self.axis, side, self.face_velocity(shape), reference_density=density)


@dataclass(frozen=True)
class CrossSlot:
    """A cross-slot ready for the flow solver.

    Attributes
    ----------
    shape : tuple of int
        ``(nx, ny, nz) = (n + 2m, n, n + 2m)``.
    n, m : int
        Nodes across an arm; node layers of each arm beyond the central square.
    offset : float
        Wall distance beyond the first/last node rows.
    half_width : float
        ``l = (n - 1 + 2 offset) / 2``.
    center : tuple of float
        Node coordinates of the centre of the cross.
    solid : ndarray of bool
        Solid nodes.
    links : flow_lbm.geometry.BoundaryLinks
        Wall links (fluid node, direction, wall fraction q).
    u_mean : float
        Mean inlet speed ``U``.
    openings : tuple of Opening
        The two inlets and two outlets.
    """

    shape: tuple
    n: int
    m: int
    offset: float
    half_width: float
    center: tuple
    solid: np.ndarray
    links: BoundaryLinks
    u_mean: float
    openings: tuple

    @property
    def width(self) -> float:
        """Channel width ``W = 2 l``."""
        return 2.0 * self.half_width

    @property
    def flow_rate(self) -> float:
        """Flow rate of each arm, ``Q = U W^2``."""
        return self.u_mean * self.width ** 2

    @property
    def flow_rate_quadrature(self) -> float:
        """The imposed inlet profile integrated with the quadrature of
        :meth:`arm_flow_rates` (the discrete ``Q`` every arm carries in steady state)."""
        o = self.openings[0]
        prof = o.face_velocity(self.shape)[0][:, self.m:self.m + self.n]  # (y, z) channel part
        return float(abs((duct_quadrature_weights(self.n, self.offset) * prof).sum()))

    def initial_velocity(self) -> np.ndarray:
        """A gentle start (3, nx, ny, nz): the fully developed profile along each arm,
        scaled linearly to zero across the central square (``|x| < l`` resp. ``|z| < l``).
        Not divergence-free in the centre, but it avoids the pressure waves of an impulsive
        start that the lightly damped lattice (tau near 1/2) rings with for a long time."""
        n, m = self.n, self.m
        nx, ny, nz = self.shape
        u = np.zeros((3,) + self.shape)
        prof = self.openings[0].face_velocity(self.shape)[0][:, m:m + n]  # (y, z) > 0
        x = np.arange(nx) - self.center[0]
        ramp_x = np.clip(np.abs(x) / self.half_width, 0.0, 1.0) * -np.sign(x)  # inwards
        u[0, :, :, m:m + n] = ramp_x[:, None, None] * prof[None]
        z = np.arange(nz) - self.center[2]
        ramp_z = np.clip(np.abs(z) / self.half_width, 0.0, 1.0) * np.sign(z)  # outwards
        u[2, m:m + n, :, :] = ramp_z[None, None, :] * prof.T[:, :, None]
        u[:, self.solid] = 0.0
        return u

    def swirl(self, amplitude: float) -> np.ndarray:
        """A swirl about the outlet (z) axis centred in the cross, (3, nx, ny, nz): the
        deterministic seed of the spiral-vortex branch.

        ``u_x = -A (y / l) g``, ``u_y = A (x / l) g``, ``u_z = 0`` with
        ``g = exp(-(x^2 + y^2 + z^2) / l^2)`` (physical coordinates, origin at the centre):
        divergence-free (``g`` depends on x and y only through ``x^2 + y^2``), zero at solid
        nodes. ``u_y`` is odd in x and ``u_x`` odd in y where the symmetric flow has them
        even: like the spiral (``omega_z`` changes sign under both mirrors) it breaks the
        ``x -> -x`` and ``y -> -y`` mirrors and keeps ``z -> -z``. Its order
        parameter (:meth:`order_parameter`) is about ``4 A / U`` (``omega_z = 2 A / l`` at
        the centre, ``W = 2 l``). As the seed of
        ``tests/validation/test_crossslot_bifurcation.py``.

        Parameters
        ----------
        amplitude : float
            ``A`` (lattice units; a positive A turns counter-clockwise seen from +z).
        """
        nx, ny, nz = self.shape
        i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
        x, y, z = self.physical(i, j, k)
        g = np.exp(-(x ** 2 + y ** 2 + z ** 2) / self.half_width ** 2)
        u = np.zeros((3,) + self.shape)
        u[0] = -amplitude * y / self.half_width * g
        u[1] = amplitude * x / self.half_width * g
        u[:, self.solid] = 0.0
        return u

    def physical(self, i, j, k):
        """Physical coordinates (origin at the centre, lattice units) of node indices."""
        return (np.asarray(i) - self.center[0], np.asarray(j) - self.center[1],
                np.asarray(k) - self.center[2])

    # -- diagnostics ------------------------------------------------------
    def arm_flow_rates(self, u: np.ndarray, station: float = 0.5,
                       rho: np.ndarray | None = None) -> dict[str, float]:
        """Flow rate through a cross-section of each arm, signed in the inlet direction
        for inlets (inwards) and the outlet direction for outlets (outwards).

        Parameters
        ----------
        u : ndarray (3, nx, ny, nz)
            Velocity field.
        station : float
            Where along the arm, from the central square (0) to the opening (1).
        rho : ndarray (nx, ny, nz), optional
            Density: with it, the mass flow rates ``int rho u . n`` (what the weakly
            compressible lattice conserves; the volume flow rates differ between arms by the
            density differences, ~0.7 % at Re = 0.4, 10 across, pressure outlets).

        Returns
        -------
        dict
            ``{"inlet-x": Q, "inlet+x": Q, "outlet-z": Q, "outlet+z": Q}``, integrated with
            the trapezoid weights of :func:`flow_lbm.geometry.duct_quadrature_weights`.
        """
        n, m = self.n, self.m
        w = duct_quadrature_weights(n, self.offset)
        d = max(1, min(m - 1, int(round(station * m))))
        lo = m  # first index of the central square along x and z
        out = {}
        # x arms: section at x index m - d (left) and m + n - 1 + d (right); (y, z) plane
        for name, i, sign in (("inlet-x", lo - d, +1), ("inlet+x", lo + n - 1 + d, -1)):
            sec = u[0, i, :, lo:lo + n]
            if rho is not None:
                sec = sec * rho[i, :, lo:lo + n]
            out[name] = float(sign * (w * sec).sum())
        for name, k, sign in (("outlet-z", lo - d, -1), ("outlet+z", lo + n - 1 + d, +1)):
            sec = u[2, lo:lo + n, :, k].T  # (y, x)
            if rho is not None:
                sec = sec * rho[lo:lo + n, :, k].T
            out[name] = float(sign * (w * sec).sum())
        return out

    def symmetry_error(self, u: np.ndarray) -> float:
        """Largest deviation from the mirror symmetries about ``x = 0`` and ``z = 0``.

        Under ``x -> -x``: ``u_x`` odd, ``u_y, u_z`` even; under ``z -> -z``: ``u_z`` odd,
        ``u_x, u_y`` even. Returns ``max |u - mirror(u)| / U`` over both mirrors.
        """
        err = 0.0
        for axis, odd in ((0, 0), (2, 2)):
            mir = np.flip(u, axis=axis + 1).copy()
            mir[odd] *= -1.0
            err = max(err, float(np.abs(u - mir).max()))
        return err / self.u_mean

    def center_speed(self, u: np.ndarray) -> float:
        """Speed at the centre of the cross over ``U`` (trilinear interpolation)."""
        p = np.array([self.center], dtype=np.float64)
        v = interpolate(np.ascontiguousarray(u, dtype=np.float64), p, kernel="linear2",
                        periodic=(False, False, False))
        return float(np.linalg.norm(v[0])) / self.u_mean

    def order_parameter(self, u: np.ndarray) -> float:
        """Normalised vorticity about the outlet axis at the centre,
        ``omega_z W / U`` with ``omega_z = du_y/dx - du_x/dy`` (central differences,
        averaged over the nodes around the centre when it falls between nodes)."""
        ux, uy = u[0], u[1]
        dvy_dx = np.zeros_like(uy)
        dvy_dx[1:-1] = 0.5 * (uy[2:] - uy[:-2])
        dux_dy = np.zeros_like(ux)
        dux_dy[:, 1:-1] = 0.5 * (ux[:, 2:] - ux[:, :-2])
        wz = dvy_dx - dux_dy
        idx = []
        for c in self.center:
            lo = int(np.floor(c))
            idx.append([lo] if c == lo else [lo, lo + 1])
        vals = [wz[i, j, k] for i in idx[0] for j in idx[1] for k in idx[2]]
        return float(np.mean(vals)) * self.width / self.u_mean


def _profile(n, offset, u_mean):
    """Fully developed square-duct profile (n, n) at the nodes with mean speed ``u_mean``."""
    a = 0.5 * (n - 1 + 2 * offset)
    y = np.arange(n) - 0.5 * (n - 1)
    Y, Z = np.meshgrid(y, y, indexing="ij")
    # G = 1, mu = 1: mean speed 0.25 * 0.562308 a^2
    u = square_duct_profile(Y, Z, a, 1.0, 1.0)
    return u * (u_mean / (0.25 * SQUARE_DUCT_Q_COEFF * a * a))


def arm_layers(resolution: int, arm_length: float, wall_offset: float = 0.5) -> int:
    """Node layers ``m = max(2, round(arm_length l))`` of each arm beyond the central square,
    ``l = (n - 1 + 2 wall_offset) / 2``: the lattice is ``(n + 2m, n, n + 2m)``."""
    return max(2, int(round(arm_length * 0.5 * (int(resolution) - 1 + 2 * wall_offset))))


def crossslot(resolution: int, arm_length: float, u_mean: float, wall_offset: float = 0.5,
              halfway: bool = False) -> CrossSlot:
    """Build the cross-slot lattice geometry.

    Parameters
    ----------
    resolution : int
        Fluid nodes ``n`` across each arm (>= 4).
    arm_length : float
        Arm length in units of ``l``, from the edge of the central square to the opening.
    u_mean : float
        Mean inlet speed ``U`` (lattice units).
    wall_offset : float
        Wall distance ``delta`` in (0, 1] beyond the first/last node rows.
    halfway : bool
        Put every wall link half way (q = 1/2) whatever ``wall_offset`` says.

    Returns
    -------
    CrossSlot
    """
    n = int(resolution)
    if n < 4:
        raise ValueError(f"crossslot: resolution must be >= 4, got {resolution}")
    if not 0 < wall_offset <= 1:
        raise ValueError(f"crossslot: wall_offset must be in (0, 1], got {wall_offset}")
    a = 0.5 * (n - 1 + 2 * wall_offset)
    m = arm_layers(n, arm_length, wall_offset)
    nx = nz = n + 2 * m
    shape = (nx, n, nz)
    c = (0.5 * (nx - 1), 0.5 * (n - 1), 0.5 * (nz - 1))
    inf = np.inf
    bar_x = box_sdf((-inf, c[1] - a, c[2] - a), (inf, c[1] + a, c[2] + a))
    bar_z = box_sdf((c[0] - a, c[1] - a, -inf), (c[0] + a, c[1] + a, inf))
    sdf = union_sdf(bar_x, bar_z)
    solid, links = links_from_sdf(sdf, shape, (False, False, False), halfway=halfway)
    prof = _profile(n, wall_offset, u_mean)  # (y, transverse)
    jj, tt = np.meshgrid(np.arange(n), np.arange(m, m + n), indexing="ij")
    openings = []
    for name, axis, side in (("inlet-x", 0, -1), ("inlet+x", 0, +1),
                             ("outlet-z", 2, -1), ("outlet+z", 2, +1)):
        face = 0 if side < 0 else shape[axis] - 1
        nodes = np.empty((n * n, 3), dtype=np.int64)
        vel = np.zeros((n * n, 3))
        if axis == 0:
            nodes[:, 0], nodes[:, 1], nodes[:, 2] = face, jj.ravel(), tt.ravel()
            vel[:, 0] = -side * prof.ravel()  # inwards
        else:
            nodes[:, 0], nodes[:, 1], nodes[:, 2] = tt.ravel(), jj.ravel(), face
            vel[:, 2] = side * prof.ravel()  # outwards
        openings.append(Opening(name, axis, side, nodes, vel))
    return CrossSlot(shape, n, m, float(wall_offset), a, c, solid, links, float(u_mean),
                     tuple(openings))
