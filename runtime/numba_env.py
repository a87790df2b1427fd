"""Point numba's on-disk kernel cache at the repository's ignored build area.

Imported by every package's ``__init__`` before any module imports numba, so a
second run (or a fresh clone, numba >= 0.68 keys its cache on file content)
loads compiled kernels instead of recompiling them. An explicit
``NUMBA_CACHE_DIR`` in the environment always wins; outside a source checkout
numba's default (``__pycache__`` beside the sources) is left alone.
"""

import os
from contextlib import contextmanager
from pathlib import Path


def configure_numba_cache() -> None:
    """Set ``NUMBA_CACHE_DIR`` to ``<repo>/build/numba-cache`` in a source checkout."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    root = Path(__file__).resolve().parents[1]
    if (root / "pyproject.toml").is_file():
        cache = root / "build" / "numba-cache"
        cache.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(cache)


@contextmanager
def numba_threads(n):
    """Run the block with ``min(n, NUMBA_NUM_THREADS)`` numba threads in the calling thread
    (``n`` None: unchanged) and give the caller back its own count afterwards, so a solver's
    thread setting does not leak into its caller (e.g. another in-process participant)."""
    # numba imported on use: 0.3 s, and at this module's import it would read its settings
    # before configure_numba_cache (run by every package's __init__) sets NUMBA_CACHE_DIR
    import numba

    saved = numba.get_num_threads()
    if n is not None:
        numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        numba.set_num_threads(saved)
