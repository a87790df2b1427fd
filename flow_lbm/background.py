"""Cached steady background flows: save a converged flow once, start later runs from it.

A run with ``run.background = "auto"`` looks for a steady flow saved earlier for the same
flow-relevant parameters (:func:`flow_key`) and, when it finds one, loads its populations
instead of spinning up from rest (a cross-slot at Re = 40 needs ~15000 steps to converge;
a later run with a cell then starts from the converged flow). A run that reaches steady
state without a cached flow saves its own.

Layout: ``<cache>/<hash>/flow.ckpt.h5`` plus ``manifest.json``, written atomically by
:func:`runtime.checkpoint.save_checkpoint` (a crashed write leaves no half file behind); the
metadata repeats the full key, so a load compares the key itself, not only its hash, and
refuses (with a message, then spins up) a flow saved for other parameters or by another
solver class (dense and sparse layouts differ; a distributed solver is not supported yet:
it spins up, with a message). ``<cache>`` is
``run.background_dir`` or, by default, ``build/flow-cache/`` in the repository.

The key (:func:`flow_key`) holds what changes the steady flow: scene type, resolution,
geometry (arm length / duct length, wall offset, wall model), drive and outlet kind, the
resolved lattice values (tau, U, Re), collision and its magic parameter, precision, and a
format version. Not in it: ``run.*`` (steps, output), ``flow.threads`` (same result), and
``scene.mach_max`` / ``scene.tau_preferred`` / ``scene.u_mean`` / ``flow.viscosity``
(they act only through the resolved tau and U, which are in it).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from runtime.checkpoint import has_checkpoint, load_checkpoint, save_checkpoint
from runtime.errors import CaseError

from flow_lbm.config import SceneType, WallModel

__all__ = ["FORMAT", "flow_key", "key_hash", "cache_dir", "lookup", "save", "BackgroundResult"]

#: Format version in every key: bump it when the saved state's meaning changes.
FORMAT = "flow-background-1"
NAME = "flow"
DEFAULT_DIR = Path(__file__).resolve().parents[1] / "build" / "flow-cache"


def flow_key(case) -> dict:
    """The flow-relevant parameters of a resolved :class:`flow_lbm.config.FlowCase` (JSON-able).

    Parameters
    ----------
    case : flow_lbm.config.FlowCase

    Returns
    -------
    dict
        Sorted-key-stable dictionary (module docstring for what is in it and why).
    """
    s, f, lat = case.scene, case.flow, case.lattice
    halfway = s.wall_model is WallModel.HALFWAY
    key = {
        "format": FORMAT,
        "scene": s.type.value,
        "resolution": int(s.resolution),
        "wall_model": s.wall_model.value,
        "wall_offset": 0.5 if halfway else float(s.wall_offset),
        "drive": s.the_drive.value,
        "outlet": s.the_outlet.value,
        "collision": f.collision.value,
        "magic": float(f.magic),
        "precision": f.precision.value,
        "tau": float(lat.tau),
        "u_mean": float(lat.u_mean),
        "re": float(lat.re),
    }
    if s.type is SceneType.CROSSSLOT:
        key["arm_length"] = float(s.arm_length)
    elif s.type is SceneType.DUCT:
        key["length"] = int(s.duct_length)
    return key


def key_hash(key: dict) -> str:
    """First 20 hex digits of the SHA-256 of the key's canonical JSON (floats by ``repr``)."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cache_dir(case) -> Path:
    """``run.background_dir`` (relative to the working directory) or :data:`DEFAULT_DIR`."""
    d = case.run.background_dir
    return Path(d) if d else DEFAULT_DIR


class BackgroundResult(dict):
    """What :func:`lookup` / :func:`save` did: ``status`` ("loaded", "missing", "refused",
    "saved", "off"), ``path``, ``hash``, ``message``."""


def _say(msg, quiet):
    if not quiet:
        print(f"flow_lbm: {msg}", file=sys.stderr)


def lookup(case, solver, quiet=False) -> BackgroundResult:
    """Load the cached steady flow of ``case`` into ``solver`` when there is one.

    Parameters
    ----------
    case : flow_lbm.config.FlowCase
    solver : flow_lbm.solver.FlowSolver
        Freshly built (its populations are replaced on success).
    quiet : bool
        No message on stderr (the result says the same).

    Returns
    -------
    BackgroundResult
        ``status`` "loaded" (solver holds the cached flow), "missing" (no cached flow
        for this key) or "refused" (a file under this hash whose key, format, shape or
        dtype does not match, or that fails its manifest check; nothing loaded).
    """
    key = flow_key(case)
    h = key_hash(key)
    where = cache_dir(case) / h
    res = BackgroundResult(hash=h, path=str(where))
    if not hasattr(solver, "state_layout"):
        res.update(status="off", message=f"background cache: not supported for {type(solver).__name__}; "
                                         "spinning up")
        _say(res["message"], quiet)
        return res
    if not has_checkpoint(where, NAME):
        res.update(status="missing", message=f"no cached background flow for key {h} in {where.parent}; "
                                             "spinning up (saved when steady)")
        _say(res["message"], quiet)
        return res
    try:
        arrays, meta = load_checkpoint(where, NAME)
    except (CaseError, OSError, KeyError, ValueError) as exc:
        res.update(status="refused", message=f"cached background flow {where} refused: {exc}; spinning up")
        _say(res["message"], quiet)
        return res
    saved = meta.get("key")
    pop = arrays.get("populations")
    why = None
    if saved != json.loads(json.dumps(key)):
        diff = sorted(k for k in set(key) | set(saved or {}) if (saved or {}).get(k) != key.get(k))
        why = f"its key differs in {', '.join(diff)}"
    elif meta.get("solver", type(solver).__name__) != type(solver).__name__:
        why = f"it was saved by {meta.get('solver')}, not {type(solver).__name__} (population layout)"
    elif pop is None or (pop.shape, pop.dtype) != solver.state_layout():
        why = "its populations do not match this lattice (shape/dtype)"
    if why:
        res.update(status="refused", message=f"cached background flow {where} refused: {why}; spinning up")
        _say(res["message"], quiet)
        return res
    solver.load_state({"populations": pop, "time_step": arrays["time_step"]})
    res.update(status="loaded", steps=int(meta.get("steps", -1)), residual=meta.get("residual"),
               message=f"started from the cached steady background flow {where} (key {h}, "
                       f"{meta.get('steps')} steps of spin-up saved, residual {meta.get('residual')})")
    _say(res["message"], quiet)
    return res


def save(case, solver, steps: int, residual: float, quiet=False) -> BackgroundResult:
    """Save ``solver``'s (steady) flow as the background flow of ``case``, atomically.

    Parameters
    ----------
    case : flow_lbm.config.FlowCase
    solver : flow_lbm.solver.FlowSolver
    steps : int
        Steps the spin-up took (recorded).
    residual : float
        Steady-state residual reached (recorded).
    quiet : bool
        No message on stderr.

    Returns
    -------
    BackgroundResult
        ``status`` "saved".
    """
    key = flow_key(case)
    h = key_hash(key)
    where = cache_dir(case) / h
    if not hasattr(solver, "state_layout"):
        return BackgroundResult(status="off", hash=h, path=str(where),
                                message=f"background cache: not supported for {type(solver).__name__}")
    st = solver.state_arrays()
    arrays = {"populations": st["populations"], "time_step": st["time_step"]}
    meta = {"step": int(steps), "steps": int(steps), "residual": float(residual), "key": key,
            "hash": h, "shape": list(solver.shape), "dtype": str(np.dtype(solver.dtype)),
            "solver": type(solver).__name__}
    save_checkpoint(where, NAME, arrays, meta)
    res = BackgroundResult(status="saved", hash=h, path=str(where),
                           message=f"saved the steady background flow to {where} (key {h})")
    _say(res["message"], quiet)
    return res
