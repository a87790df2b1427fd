"""Collision models, selected by name from a registry.

``COLLISIONS`` maps a name to a :class:`CollisionModel`. A model knows how to turn the
relaxation time (scalar or per node) into its relaxation rates and carries a plain numpy
implementation (the test oracle, :meth:`CollisionModel.collide`). The fast kernels are
generated per model by :mod:`flow_lbm.kernels._generate` from the same formulas.

Register a new model with :func:`register`; the generated kernels only exist for the models
the generator knows (``kernel_key``).
"""

from __future__ import annotations

from .base import CollisionModel, equilibrium, guo_source
from .bgk import BGK
from .trt import TRT, WALL_MAGIC, trt_tau_minus

COLLISIONS: dict[str, CollisionModel] = {}


def register(model: CollisionModel) -> CollisionModel:
    """Add ``model`` to :data:`COLLISIONS` under ``model.name`` (refuses duplicates)."""
    if model.name in COLLISIONS:
        raise ValueError(f"collision model {model.name!r} already registered")
    COLLISIONS[model.name] = model
    return model


def get_collision(name: str) -> CollisionModel:
    """The registered model called ``name``; ValueError listing the known names otherwise."""
    try:
        return COLLISIONS[name]
    except KeyError:
        raise ValueError(f"collision: unknown model {name!r}; known: {sorted(COLLISIONS)}") from None


register(BGK())
register(TRT())

__all__ = ["COLLISIONS", "register", "get_collision", "CollisionModel", "BGK", "TRT",
           "equilibrium", "guo_source", "trt_tau_minus", "WALL_MAGIC"]
