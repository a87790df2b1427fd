"""Record the interface fields of a run to HDF5, and read them back for replay.

Each participant records its own writes to ``<dir>/<role>.h5`` (so MPI participants
never share a file)::

    attrs: role, nsteps, scheme, every, declarations (JSON, every participant's)
    init/<field>        value written at initialization
    steps/<field>       (K,) int64, the steps recorded
    data/<field>        (K, *shape) values, in the field's dtype

With ``every = 1`` the recording holds every write of the run, and any single
participant re-run on it (:mod:`coupler.transports.replay`) sees exactly the inputs it
saw live, so its outputs are reproduced bitwise.  ``every = k > 1`` keeps one step in
k for analysis; it cannot be replayed.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from coupler.contract import INIT, Declaration, Plan
from runtime.errors import CaseError

__all__ = ["Recorder", "Recording", "declaration_to_json", "declaration_from_json"]


def declaration_to_json(d: Declaration) -> dict:
    """A JSON-able form of a declaration."""
    return {"role": d.role,
            "writes": {n: [list(shape), str(np.dtype(dt))] for n, (shape, dt) in d.writes.items()},
            "reads": dict(d.reads)}


def declaration_from_json(data: dict) -> Declaration:
    """Inverse of :func:`declaration_to_json`."""
    return Declaration(data["role"],
                       writes={n: (tuple(s), dt) for n, (s, dt) in data["writes"].items()},
                       reads=dict(data["reads"]))


class Recorder:
    """Records one participant's writes.

    Parameters
    ----------
    directory : path-like
        Folder of the recording (created).
    role : str
    every : int
        Record steps ``0, k, 2k, ...`` (and the initial values always).
    """

    def __init__(self, directory, role: str, every: int = 1):
        if every < 1:
            raise CaseError(f"coupling.record_every: {every} must be >= 1 to record")
        self.path = Path(directory) / f"{role}.h5"
        self.role, self.every = role, int(every)
        self.file = None

    def start(self, plan: Plan, nsteps: int, declarations, restart_step: int | None = None) -> None:
        """Open the file and store the run's metadata.

        With ``restart_step`` (a restarted run) an existing recording is continued: the
        writes before that step are kept, later ones dropped, and the length set to
        ``nsteps``.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.nsteps = nsteps
        self.nrec = -(-nsteps // self.every)
        if restart_step is not None and self.path.is_file():
            self.file = h5py.File(self.path, "a")
            self.file.attrs["nsteps"] = int(nsteps)
            for name in list(self.file.get("data", ())):
                data, steps = self.file[f"data/{name}"], self.file[f"steps/{name}"]
                kept = steps[...][:self.nrec]
                kept[kept >= restart_step] = -1
                data.resize(self.nrec, axis=0)
                steps.resize(self.nrec, axis=0)
                steps[...] = np.concatenate([kept, np.full(self.nrec - len(kept), -1, np.int64)])
            return
        self.file = h5py.File(self.path, "w")
        self.file.attrs.update(role=self.role, nsteps=int(nsteps), scheme=plan.scheme.value,
                               every=self.every,
                               declarations=json.dumps([declaration_to_json(d)
                                                        for d in declarations]))

    def write(self, name: str, step: int, array: np.ndarray) -> None:
        """Record the write of ``name`` at ``step`` (if ``step`` is a recorded step)."""
        if step == INIT:
            if f"init/{name}" not in self.file:  # a restart continues the earlier recording
                self.file.create_dataset(f"init/{name}", data=array)
            return
        if step % self.every:
            return
        if f"data/{name}" not in self.file:
            self.file.create_dataset(f"data/{name}", shape=(self.nrec,) + array.shape,
                                     maxshape=(None,) + array.shape,
                                     dtype=array.dtype, chunks=(1,) + array.shape)
            self.file.create_dataset(f"steps/{name}", data=np.full(self.nrec, -1, np.int64),
                                     maxshape=(None,))
        i = step // self.every
        self.file[f"data/{name}"][i] = array
        self.file[f"steps/{name}"][i] = step

    def close(self) -> None:
        """Close the file (also after a failure: what was written stays readable)."""
        if self.file is not None and self.file.id.valid:
            self.file.close()


class Recording:
    """A recording folder opened for replay.

    Parameters
    ----------
    directory : path-like
        Folder written by :class:`Recorder` (``<run>/interface``).

    Raises
    ------
    CaseError
        If the folder holds no recording or its files disagree.
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        files = sorted(self.directory.glob("*.h5"))
        if not files:
            raise CaseError(f"--recording {self.directory}: no interface recording (*.h5) there")
        self.files = {}
        for p in files:
            f = h5py.File(p, "r")
            self.files[str(f.attrs["role"])] = f
        first = next(iter(self.files.values()))
        self.nsteps = int(first.attrs["nsteps"])
        self.scheme = str(first.attrs["scheme"])
        self.every = int(first.attrs["every"])
        self.declarations = [declaration_from_json(d)
                             for d in json.loads(first.attrs["declarations"])]
        for role, f in self.files.items():
            if (int(f.attrs["nsteps"]), str(f.attrs["scheme"])) != (self.nsteps, self.scheme):
                raise CaseError(f"--recording {self.directory}: {role}.h5 is from another run")
        self._index = {}

    def roles(self) -> tuple:
        """Roles recorded."""
        return tuple(self.files)

    def has(self, role: str, name: str) -> bool:
        """True if ``role``'s file holds writes of ``name``."""
        f = self.files.get(role)
        return f is not None and (f"data/{name}" in f or f"init/{name}" in f)

    def value(self, role: str, name: str, step: int) -> np.ndarray:
        """The recorded write of ``name`` by ``role`` at ``step`` (``INIT``: initial value).

        Raises
        ------
        CaseError
            Naming the field and step when the recording does not hold that write.
        """
        f = self.files.get(role)
        if f is None:
            raise CaseError(f"{name}: the recording {self.directory} has no {role}.h5")
        if step == INIT:
            if f"init/{name}" not in f:
                raise CaseError(f"{name}: the recording holds no initial value")
            return f[f"init/{name}"][...]
        if f"data/{name}" not in f:
            raise CaseError(f"{name}: not in the recording {self.directory}/{role}.h5")
        key = (role, name)
        if key not in self._index:
            steps = f[f"steps/{name}"][...]
            self._index[key] = {int(s): i for i, s in enumerate(steps) if s >= 0}
        i = self._index[key].get(step)
        if i is None:
            raise CaseError(f"{name}: the recording holds no write at step {step} (recorded "
                            f"every {self.every} steps; record with record_every = 1 to replay)")
        return f[f"data/{name}"][i]

    def close(self) -> None:
        """Close the files."""
        for f in self.files.values():
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
