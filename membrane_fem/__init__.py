"""membrane_fem: the cell membrane as linear triangles on a closed surface (Skalak /
neo-Hookean elasticity, membrane viscosity, Helfrich bending, continuum damage).

Layout (one operator per module; physics, numerics and driver apart):

* :mod:`.mesh` -- sphere meshes (subdivided octahedron / icosahedron), meshio input, checks;
* :mod:`.laws` -- registry of W(I1, I2) laws (:mod:`.laws.skalak`, :mod:`.laws.neohookean`);
* :mod:`.reference` -- per-triangle reference-shape data;
* :mod:`.elastic_numba` -- fused numba elastic + damage force kernel (the per-step path);
* :mod:`.elastic_skfem` -- scikit-fem surface assembly: energy, gradient, tangent matrix;
* :mod:`.bending` -- Helfrich bending, exact gradient of a cotangent/Voronoi discrete energy;
* :mod:`.viscosity` -- membrane viscosity by a Maxwell branch (Yazdani & Bagchi);
* :mod:`.damage` -- continuum damage (eqn (13)), permeability;
* :mod:`.diagnostics` -- volume, area, centroid, D_XZ, height, damage measures;
* :mod:`.solver` -- :class:`Membrane`, the state and per-step operations;
* :mod:`.quasistatic`, :mod:`.scenes`, :mod:`.__main__` -- standalone scenes and CLI;
* :mod:`.config` -- case-file dataclasses; :mod:`.participant` -- the coupler adapter.

Forces returned by :meth:`Membrane.forces` are the forces ON THE FLUID, -dE/dx.
The public names below are imported lazily (importing the package loads no numba kernel).
"""

import importlib

from runtime.numba_env import configure_numba_cache

configure_numba_cache()

_LAZY = {
    "Membrane": "solver", "DamageParams": "solver", "MembraneRuptureError": "solver",
    "get_law": "laws", "LAWS": "laws",
    "octahedron_sphere": "mesh", "icosahedron_sphere": "mesh", "read_mesh": "mesh",
    "check_closed_oriented": "mesh",
    "MembraneConfig": "config", "MembraneCase": "config",
}
__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
