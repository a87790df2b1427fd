"""Test helper: every dataset of the HDF5 files of a folder, for bitwise comparisons of runs."""

from pathlib import Path

import h5py


def h5_datasets(folder: Path) -> dict:
    """``{"<file stem>/<dataset path>": array}`` for every ``*.h5`` file in ``folder``."""
    out = {}
    for p in sorted(Path(folder).glob("*.h5")):
        with h5py.File(p) as f:
            f.visititems(lambda k, v: out.__setitem__(f"{p.stem}/{k}", v[...])
                         if isinstance(v, h5py.Dataset) else None)
    return out
