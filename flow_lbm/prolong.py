"""Grid sequencing for the spin-up: a steady flow computed on a coarser lattice, carried over.

A cross-slot at Re = 40 needs about ten convective times ``l / U`` from rest to become steady;
at 80 nodes across that is 14 500 steps of 12.8 M nodes. The same flow on the lattice with half
the nodes across (same Re, same lattice speed U, so ``nu`` and ``tau - 1/2`` halve and ``l / U``
is half as many steps) costs 1/16 as much. Its macroscopic fields, interpolated onto the fine
lattice, start the fine spin-up, which then only has to remove the coarse lattice's error and
the interpolation's, in a short relaxation (measured in docs/validation/spinup_prolongation.md).

Interpolation: node ``i`` of a lattice with ``n`` nodes across a channel of halfway walls sits
at ``x = (i + 1/2) W / n`` from the wall, so fine node ``i_f`` is at coarse index
``i_c = (i_f + 1/2) / r - 1/2`` (``r = n_f / n_c``, along every axis: the arms have ``m = r m_c``
nodes too). Velocity: trilinear in the coarse fluid nodes with the solid nodes at ``u = 0`` (the
halfway no-slip), in units of the lattice speed, which both lattices share; density:
trilinear over the coarse fluid nodes only (weights renormalised), ``delta rho = p / c_s^2`` in
lattice units being the same on both lattices at the same U and Re. The fine populations are
then set to the equilibrium of these fields (the non-equilibrium part relaxes within a few
``tau``).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

__all__ = ["coarse_coordinates", "prolong_fields"]


def coarse_coordinates(fine_shape, ratio: int) -> list[np.ndarray]:
    """Coarse index of every fine node along each axis: ``(i_f + 1/2) / r - 1/2``."""
    return [(np.arange(n) + 0.5) / ratio - 0.5 for n in fine_shape]


def _interp(field, coords, fine_shape):
    grid = np.meshgrid(*coords, indexing="ij")
    return map_coordinates(field, grid, order=1, mode="nearest").reshape(fine_shape)


def prolong_fields(rho_c, u_c, solid_c, fine_shape, ratio: int = 2):
    """Density and velocity of a coarse lattice on the fine one (module docstring).

    Parameters
    ----------
    rho_c : ndarray (nx, ny, nz)
    u_c : ndarray (3, nx, ny, nz)
    solid_c : bool ndarray (nx, ny, nz) or None
    fine_shape : tuple of int
        ``ratio`` times the coarse shape along every axis.
    ratio : int

    Returns
    -------
    rho_f : ndarray (fine_shape)
    u_f : ndarray (3, *fine_shape)
    """
    fine_shape = tuple(int(n) for n in fine_shape)
    if any(f != ratio * c for f, c in zip(fine_shape, rho_c.shape)):
        raise ValueError(f"prolong_fields: fine shape {fine_shape} is not {ratio} x the coarse "
                         f"shape {rho_c.shape}")
    fluid = np.ones(rho_c.shape) if solid_c is None else (~np.asarray(solid_c)).astype(float)
    coords = coarse_coordinates(fine_shape, ratio)
    w = _interp(fluid, coords, fine_shape)
    num = _interp(np.where(fluid > 0, rho_c, 0.0), coords, fine_shape)
    rho_f = np.where(w > 0, num / np.where(w > 0, w, 1.0), 1.0)
    u_f = np.empty((3,) + fine_shape)
    for a in range(3):
        u_f[a] = _interp(np.where(fluid > 0, u_c[a], 0.0), coords, fine_shape)
    return rho_f, u_f
