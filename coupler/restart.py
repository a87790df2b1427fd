"""Checkpoint and restart of a coupled run.

With ``coupling.checkpoint_every = K`` every participant saves, after all its stages of
each step ``s`` with ``(s + 1) % K == 0``, one file ``DIR/checkpoints/<role>.ckpt.h5``
(:func:`runtime.checkpoint.save_checkpoint`, ``meta["step"] = s + 1``, the number of
completed steps) holding

- ``state.<key>``: its own state, :meth:`Participant.checkpoint_state` (``meta["state"]``
  holds the JSON part);
- ``inflight.<field>``: its writes of step ``s`` that a reader consumes at step ``s + 1``
  (:func:`inflight_fields`: the writing stage comes after the reading stage in the step,
  e.g. ``membrane.positions`` of ``membrane.move`` read by ``flow.step``);
- ``diagnostics.steps`` / ``diagnostics.values``: its diagnostics series so far, so the
  restarted run's ``run.h5`` holds the whole time series.

A checkpoint counts only when every participant has written the same step: each one
writes into ``checkpoints/.pending/<step>/`` and the last of them moves the complete set
into ``checkpoints/`` under the folder's lock (:func:`save_coupled`).  A run that fails
(an instability, a crash) therefore leaves the last complete set in place, never a mix
of steps, although the participants run ahead of each other by a few steps.

Restart (``python -m coupler run CASE --out DIR --restart``, ``run_case(restart=True)``):
:func:`check_restart` refuses, before anything is written, ``--force``, a missing
checkpoint, checkpoints at different steps and a case that differs from the one in
``DIR/case.resolved.json`` in anything but ``coupling.steps``.  Every participant then
runs ``initialize`` as usual (``context.restart_step`` tells it; the values it writes
go only to the readers that read them inside ``initialize``), ``restore_state``, and
writes its saved in-flight arrays as the writes of step ``k - 1``; the loop runs steps
``k .. nsteps - 1``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coupler.contract import INIT
from runtime.caseio import as_dict
from runtime.checkpoint import checkpoint_entry, load_checkpoint, locked, read_manifest, \
    save_checkpoint, write_manifest
from runtime.errors import CaseError
from runtime.output import _json_default, _readable, check_output

__all__ = ["CHECKPOINTS", "inflight_fields", "init_receivers", "inflight_receivers",
           "save_coupled", "Restored", "load_restart", "case_change", "check_restart",
           "prepare_restart"]

CHECKPOINTS = "checkpoints"
"""Folder of the checkpoints inside the run folder."""

PENDING = ".pending"
"""Sub-folder of the checkpoints of a step not yet written by every participant."""


def inflight_fields(plan, role: str) -> tuple:
    """Per-step fields ``role`` writes at step ``s`` that some reader reads at step ``s + 1``."""
    return tuple(n for n in plan.written[role] if n in plan.readers
                 and any(plan.source(n, r, 1) == 0 for r in plan.readers[n]))


def init_receivers(plan, name: str, nsteps: int) -> tuple:
    """Readers of a restarted run that get ``name``'s value of initialization: those that
    read it inside ``initialize`` (at step 0 the others would read it, not at step ``k``)."""
    return tuple(r for r in plan.receivers(name, INIT, nsteps) if name in plan.init_inputs(r))


def inflight_receivers(plan, name: str, step: int, nsteps: int) -> tuple:
    """Readers of a restart from ``step`` that read ``name``'s write of ``step - 1``."""
    return tuple(r for r in plan.receivers(name, step - 1, nsteps)
                 if plan.source(name, r, step) == step - 1)


def _key(name: str, what: str, role: str) -> str:
    if not isinstance(name, str) or not name or "/" in name:
        raise ValueError(f"{role}.checkpoint_state: {what} key {name!r} must be a non-empty "
                         "string without '/'")
    return name


def save_coupled(directory, role: str, roles, step: int, participant, inflight: dict,
                 result, scheme: str) -> bool:
    """Write ``role``'s checkpoint of ``step``; commit the set once every role has written it.

    Parameters
    ----------
    directory : path-like
        ``DIR/checkpoints``.
    role : str
    roles : sequence of str
        Every participant of the run.
    step : int
        Completed steps.
    participant : Participant
    inflight : dict
        ``{field: copy of the write of step - 1}`` (:func:`inflight_fields`).
    result : coupler.participant.Result
        Its diagnostics so far.
    scheme : str

    Returns
    -------
    bool
        True when this call committed the set (it was the last participant of ``step``).
    """
    directory = Path(directory)
    state, pmeta = participant.checkpoint_state()
    arrays = {f"state.{_key(k, 'array', role)}": np.asarray(v) for k, v in state.items()}
    arrays.update({f"inflight.{n}": a for n, a in inflight.items()})
    keys = list(result.diagnostics)
    arrays["diagnostics.steps"] = np.asarray(result.steps, dtype=np.int64)
    arrays["diagnostics.values"] = np.array([result.diagnostics[k] for k in keys],
                                            dtype=np.float64).reshape(len(keys), len(result.steps))
    meta = {"step": int(step), "role": role, "scheme": scheme, "state": pmeta or {},
            "diagnostics": keys, "inflight": sorted(inflight)}
    try:
        json.dumps(meta)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{role}.checkpoint_state: the meta dict is not JSON-able ({exc})") \
            from None
    pending = directory / PENDING / f"{int(step):09d}"
    save_checkpoint(pending, role, arrays, meta)
    with locked(directory):
        entries = read_manifest(pending)
        if not all(entries.get(r, {}).get("step") == step for r in roles):
            return False
        manifest = read_manifest(directory)
        for r in roles:
            os.replace(pending / entries[r]["file"], directory / entries[r]["file"])
            manifest[r] = entries[r]
        write_manifest(directory, manifest)
        for old in (directory / PENDING).iterdir():
            if old.is_dir() and old.name.isdigit() and int(old.name) <= step:
                shutil.rmtree(old, ignore_errors=True)
    return True


@dataclass
class Restored:
    """One participant's checkpoint, read back for a restart.

    Attributes
    ----------
    step : int
        Completed steps at the checkpoint (the restart's first step).
    arrays, meta
        For :meth:`Participant.restore_state` (keys without ``state.``).
    inflight : dict
        ``{field: array}``: its writes of step ``step - 1`` read at ``step``.
    steps, diagnostics
        Its diagnostics series so far (as in :class:`coupler.participant.Result`).
    """

    step: int
    arrays: dict
    meta: dict
    inflight: dict = field(default_factory=dict)
    steps: list = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)


def load_restart(out_dir, role: str, plan=None, nsteps: int | None = None) -> Restored:
    """Read ``role``'s checkpoint from the run folder ``out_dir``.

    Raises
    ------
    CaseError
        No (or a damaged) checkpoint, one of another role, a run shorter than the
        checkpoint, or in-flight fields other than the plan's.
    """
    if out_dir is None:
        raise CaseError("--restart: needs the run folder (--out) that holds the checkpoints")
    arrays, meta = load_checkpoint(Path(out_dir) / CHECKPOINTS, role)
    step = int(meta["step"])
    if meta.get("role") != role:
        raise CaseError(f"--restart: {role}.ckpt.h5 is not a coupled checkpoint of {role!r}")
    if nsteps is not None and nsteps < step:
        raise CaseError(f"coupling.steps: {nsteps} is before the checkpoint at step {step}")
    if plan is not None:
        want = sorted(inflight_fields(plan, role))
        if sorted(meta["inflight"]) != want:
            raise CaseError(f"--restart: {role}'s checkpoint holds the in-flight fields "
                            f"{meta['inflight']}, this run needs {want} (the case changed)")
    keys = meta["diagnostics"]
    steps = [int(s) for s in arrays["diagnostics.steps"]]
    values = arrays["diagnostics.values"]
    return Restored(step=step,
                    arrays={k[6:]: v for k, v in arrays.items() if k.startswith("state.")},
                    meta=meta["state"],
                    inflight={n: arrays[f"inflight.{n}"] for n in meta["inflight"]},
                    steps=steps,
                    diagnostics={k: [float(v) for v in values[i]] for i, k in enumerate(keys)})


def _difference(old, new, path=()):
    """Dotted path of the first difference between two JSON trees, or None."""
    if isinstance(old, dict) and isinstance(new, dict):
        for k in list(old) + [k for k in new if k not in old]:
            if k not in old or k not in new:
                return path + (k,)
            d = _difference(old[k], new[k], path + (k,))
            if d is not None:
                return d
        return None
    return None if old == new else path


def _case_key(path) -> str:
    # sections.<role>.x and extra.<table>.x are the case file's <role>.x and <table>.x
    if path and path[0] in ("sections", "extra"):
        path = path[1:]
    return ".".join(str(p) for p in path) or "case"


def case_change(old: dict, case) -> tuple | None:
    """The first key (other than ``coupling.steps`` and the case's path) in which ``case``
    differs from a resolved case ``old`` (``case.resolved.json``), as ``(dotted key, old value,
    new value)`` ("(absent)" for a missing key); None when they are the same."""
    new = json.loads(json.dumps(as_dict(case), default=_json_default))
    for tree in (old, new):
        tree.pop("path", None)
        if isinstance(tree.get("coupling"), dict):
            tree["coupling"].pop("steps", None)
    diff = _difference(old, new)
    if diff is None:
        return None
    was, now = old, new
    for p in diff:
        was = was.get(p, "(absent)") if isinstance(was, dict) else was
        now = now.get(p, "(absent)") if isinstance(now, dict) else now
    return _case_key(diff), was, now


def check_restart(case, out_dir, force: bool = False) -> int:
    """The checks of ``--restart`` on the run folder, before anything is written.

    Returns
    -------
    int
        The step of the checkpoints (the restart's first step).

    Raises
    ------
    CaseError
        ``--force`` given; no ``case.resolved.json``; a case key other than
        ``coupling.steps`` changed (named); a participant without a checkpoint; the
        checkpoints at different steps (roles and steps named); a damaged checkpoint;
        ``coupling.steps`` before the checkpoint.
    """
    out = Path(out_dir)
    for role in case.roles:
        check_output(out, role, force=force, restart=True)
    stored = out / "case.resolved.json"
    if not stored.is_file():
        raise CaseError(f"--restart: {out} holds no case.resolved.json (not a coupled run folder)")
    changed = case_change(json.loads(stored.read_text()), case)
    if changed is not None:
        key, was, now = changed
        raise CaseError(f"{key}: differs from the run in {out} (was {was!r}, now {now!r}); a "
                        "restart may change only coupling.steps")
    directory = out / CHECKPOINTS
    steps = {r: int(read_manifest(directory)[r]["step"]) for r in case.roles}
    if len(set(steps.values())) > 1:
        raise CaseError(f"--restart: the checkpoints in {directory} are at different steps ("
                        + ", ".join(f"{r} at step {s}" for r, s in steps.items())
                        + "); every participant must restart from the same step")
    for role in case.roles:
        checkpoint_entry(directory, role)
    step = next(iter(steps.values()))
    if case.coupling.steps < step:
        raise CaseError(f"coupling.steps: {case.coupling.steps} is before the checkpoint at "
                        f"step {step} in {directory}")
    return step


def prepare_restart(out_dir) -> Path:
    """Clear what the interrupted run left that the restart must not read: its failure
    reports (``failed.*.txt``, ``fatal.*.txt``), the participants' last reports and
    incomplete checkpoint sets (the outputs are repaired by each participant's
    :func:`runtime.output.resume_run_writer`)."""
    out = Path(out_dir)
    for pattern in ("failed.*.txt", "fatal.*.txt", ".failed.*.part", ".participant.*.json*",
                    ".stop"):
        for p in out.glob(pattern):
            p.unlink()
    shutil.rmtree(out / CHECKPOINTS / PENDING, ignore_errors=True)
    _set_aside_broken_recordings(out / "interface")
    return out


def _set_aside_broken_recordings(folder: Path) -> None:
    """A recording (``record_every``) is one HDF5 file kept open by its writer, so a kill can
    leave it unreadable: keep it as ``.<role>.h5.broken`` (reported on stderr) and let the
    restarted run record afresh from its first step."""
    for p in sorted(folder.glob("*.h5")) if folder.is_dir() else ():
        if not _readable(p):
            os.replace(p, p.with_name(f".{p.name}.broken"))
            sys.stderr.write(f"[coupler] {p} of the interrupted run cannot be read (kept as "
                             f".{p.name}.broken); the recording restarts with this run\n")
