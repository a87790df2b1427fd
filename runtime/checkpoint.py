"""Atomic per-participant checkpoints with a manifest.

A checkpoint is one HDF5 file ``<name>.ckpt.h5`` holding every array a
participant needs to restart bitwise, and its metadata as JSON in an attribute.
It is written to a temporary file and moved into place with :func:`os.replace`,
so a crash while writing leaves the previous checkpoint intact; the manifest
``checkpoints.json`` (also replaced atomically) lists each participant's
checkpoint with its step and a SHA-256 of the file, checked on load.  Several
participants may save into one folder at once (the coupled run's threads or
processes): the manifest is updated under an exclusive lock (:func:`locked`).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from pathlib import Path

import h5py
import numpy as np

from runtime.errors import CaseError

__all__ = ["save_checkpoint", "load_checkpoint", "has_checkpoint", "checkpoint_entry",
           "read_manifest", "write_manifest", "locked", "sha256"]

MANIFEST = "checkpoints.json"
LOCK = ".lock"


def sha256(path) -> str:
    """SHA-256 (hex) of a file."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(directory) -> dict:
    """``{name: {"file", "step", "sha256"}}`` of the checkpoints in ``directory`` ({} if none)."""
    path = Path(directory) / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else {}


def write_manifest(directory, manifest: dict) -> None:
    """Replace the manifest of ``directory`` atomically (call it under :func:`locked`)."""
    directory = Path(directory)
    tmp = directory / f".{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp, directory / MANIFEST)


@contextlib.contextmanager
def locked(directory):
    """Hold the exclusive lock of a checkpoint folder (``flock`` on ``<directory>/.lock``).

    Each holder opens the lock file itself, so the lock excludes threads of one process
    as well as other processes.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / LOCK, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def save_checkpoint(directory, name: str, arrays: dict, meta: dict) -> Path:
    """Write a checkpoint atomically and record it in the manifest.

    Parameters
    ----------
    directory : path-like
        Folder of the checkpoints (created if needed).
    name : str
        Participant name (``"flow"``, ``"membrane"``, ...).
    arrays : dict of str to ndarray
        Every array needed for a bitwise restart, stored exactly (no compression loss).
    meta : dict
        JSON-able metadata; must contain ``"step"``.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if "step" not in meta:
        raise ValueError("checkpoint meta needs a 'step'")
    final = directory / f"{name}.ckpt.h5"
    tmp = directory / f".{name}.ckpt.h5.tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs["meta"] = json.dumps(meta)
        for key, arr in arrays.items():
            f.create_dataset(key, data=np.asarray(arr))
    digest = sha256(tmp)
    with locked(directory):
        os.replace(tmp, final)
        manifest = read_manifest(directory)
        manifest[name] = {"file": final.name, "step": int(meta["step"]), "sha256": digest}
        write_manifest(directory, manifest)
    return final


def has_checkpoint(directory, name: str) -> bool:
    """Whether the manifest in ``directory`` lists a checkpoint of ``name``."""
    return name in read_manifest(directory)


def checkpoint_entry(directory, name: str) -> dict:
    """The manifest entry of ``name``'s checkpoint, after checking the file against it.

    Raises
    ------
    CaseError
        No checkpoint of that name, or the file does not match its manifest entry.
    """
    directory = Path(directory)
    entry = read_manifest(directory).get(name)
    if entry is None:
        raise CaseError(f"restart: no checkpoint of {name!r} in {directory}")
    path = directory / entry["file"]
    if not path.is_file() or sha256(path) != entry["sha256"]:
        raise CaseError(f"restart: checkpoint {path} is missing or does not match its manifest")
    return entry


def load_checkpoint(directory, name: str) -> tuple[dict, dict]:
    """Read a checkpoint back, verifying it against the manifest.

    Returns
    -------
    arrays : dict of str to ndarray
    meta : dict

    Raises
    ------
    CaseError
        No checkpoint of that name, or the file does not match its manifest entry.
    """
    directory = Path(directory)
    path = directory / checkpoint_entry(directory, name)["file"]
    with h5py.File(path, "r") as f:
        meta = json.loads(f.attrs["meta"])
        arrays = {k: f[k][...] for k in f}
    return arrays, meta
