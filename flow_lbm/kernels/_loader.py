"""Generated kernel modules: written on first use into the ignored build area, imported by path.

The bulk kernels of both flow storages are generated source (:mod:`._generate`,
:mod:`flow_lbm.sparse_kernels._generate`). Each variant asked for is written, with the imports
it needs, to its own module file ``<folder>/<group>/<name>_<hash>.py`` where ``<hash>`` is the
first 16 hex digits of the SHA-256 of the file's text, so a change of the formulas gives a new
file and numba never loads a stale compilation for it. ``<folder>`` is, in this order:

1. ``$CELLFLOW_GENERATED_DIR`` when set;
2. ``<repo>/build/generated`` in a source checkout (the repository root is the parent of the
   package that holds a ``pyproject.toml``, as for :func:`runtime.numba_env.configure_numba_cache`);
3. ``$XDG_CACHE_HOME/cellflow/generated``, or ``~/.cache/cellflow/generated``.

A file is written only when it is missing or its content differs, through a temporary file in
the same folder and :func:`os.replace`, so several MPI ranks or processes generating the same
variant at once each see either no file or the whole one, and an existing file is left as it
is (mtime included). numba 0.68 stamps its cache index with the SHA-256 of the source file's
content (``numba/core/caching.py``, ``_SourceFileBackedLocatorMixin.get_source_stamp``) under
a cache folder named after the source file's directory, so the compiled kernel is reused by
the next process and by a fresh clone once compiled there.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

ENV_DIR = "CELLFLOW_GENERATED_DIR"
"""Environment variable that names the folder of the generated modules (wins over the rest)."""

HASH_DIGITS = 16
"""Hex digits of the SHA-256 of a module's text in its file name."""


def generated_dir() -> Path:
    """The folder generated kernel modules are written to (see the module docstring)."""
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file():
        return root / "build" / "generated"
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "cellflow" / "generated"


def module_path(group: str, name: str, text: str) -> Path:
    """Path of the module file holding ``text`` (kernel ``name``) under ``group``
    (a sub-folder, e.g. ``"flow_lbm/kernels"``)."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:HASH_DIGITS]
    return generated_dir() / group / f"{name}_{digest}.py"


def write_module(path: Path, text: str) -> bool:
    """Write ``text`` to ``path`` unless the file already holds it; True when written.

    The text goes to a temporary file in the same folder first and is then moved over
    ``path`` with :func:`os.replace` (atomic on one file system), so a concurrent reader or
    writer never sees a partial file.
    """
    data = text.encode()
    try:
        if path.read_bytes() == data:
            return False
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)  # mkstemp's 0600 would hide a shared build area from other users
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return True


def load_kernel(package: str, group: str, name: str, text: str):
    """Write ``text`` (if needed) to its module file and return its attribute ``name``.

    The module is registered in :data:`sys.modules` as ``<package>._gen_<file stem>``, a name
    that depends only on the variant and its text, so a second call in the same process (or a
    second solver) gets the same dispatcher and numba compiles it at most once.
    """
    path = module_path(group, name, text)
    write_module(path, text)
    modname = f"{package}._gen_{path.stem}"
    mod = sys.modules.get(modname)
    if mod is None:
        spec = importlib.util.spec_from_file_location(modname, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[modname] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[modname]
            raise
    return getattr(mod, name)
