"""Generated bulk kernels (flow_lbm.kernels._loader): one module per variant in the build area,
named by the hash of its text, written only when missing or different (atomically, safe for
concurrent writers), imported once and memoised; numba's cache serves a fresh process.
"""

import hashlib
import inspect
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flow_lbm.kernels import _generate, _loader, bulk_kernel
from flow_lbm.sparse_kernels import _generate as sparse_generate
from flow_lbm.sparse_kernels import sparse_bulk_kernel

REPO = Path(__file__).resolve().parents[2]


def test_folder_rules(monkeypatch, tmp_path):
    monkeypatch.setenv(_loader.ENV_DIR, str(tmp_path))
    assert _loader.generated_dir() == tmp_path
    monkeypatch.delenv(_loader.ENV_DIR)
    assert _loader.generated_dir() == REPO / "build" / "generated"  # a source checkout


def test_file_named_by_hash_written_once(monkeypatch, tmp_path):
    monkeypatch.setenv(_loader.ENV_DIR, str(tmp_path))
    name, text = _generate.module_source("odd", "trt", "fieldlam", "field", "f32", True)
    path = _loader.module_path(_generate.GROUP, name, text)
    digest = hashlib.sha256(text.encode()).hexdigest()[:_loader.HASH_DIGITS]
    assert path == tmp_path / "flow_lbm" / "kernels" / f"aa_odd_trt_fieldlam_field_f32_u_{digest}.py"
    assert _loader.write_module(path, text)
    assert path.stat().st_mode & 0o777 == 0o644  # readable by others sharing the folder
    os.utime(path, (1e9, 1e9))
    assert not _loader.write_module(path, text)  # present: left alone, mtime kept
    assert path.stat().st_mtime == 1e9 and path.read_text() == text
    path.write_text(text[:100])  # a truncated file is replaced
    assert _loader.write_module(path, text) and path.read_text() == text
    other = _loader.module_path(_generate.GROUP, name, text + "\n")
    assert other != path  # other formulas, other file: numba never sees a stale source
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left


WRITER = """
import importlib.util, os, sys
spec = importlib.util.spec_from_file_location("loader", sys.argv[1])
loader = importlib.util.module_from_spec(spec)
spec.loader.exec_module(loader)
path, text = loader.Path(sys.argv[2]), open(sys.argv[3]).read()
bad = 0
for _ in range(300):
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    loader.write_module(path, text)
    try:
        bad += path.read_text() != text
    except FileNotFoundError:  # another writer's unlink
        pass
print(bad)
"""


def test_concurrent_writers(tmp_path):
    """Four processes that each delete, write and read back the same module 300 times never
    read a partial file, and leave the whole file and no temporary behind."""
    name, text = sparse_generate.module_source("even", "bgk", "field", "scalar", "f64")
    src = tmp_path / "text"
    src.write_text(text)
    path = tmp_path / "gen" / f"{name}.py"
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, _loader.__file__, str(path), str(src)],
                              stdout=subprocess.PIPE, text=True) for _ in range(4)]
    bad = [int(p.communicate(timeout=120)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert bad == [0, 0, 0, 0]
    _loader.write_module(path, text)
    assert path.read_text() == text
    assert [p.name for p in path.parent.iterdir()] == [path.name]


def test_kernels_come_from_their_generated_module():
    for kernel, (name, text), group in (
            (bulk_kernel("even", "bgk", "none", "scalar", "f64"),
             _generate.module_source("even", "bgk", "none", "scalar", "f64"), _generate.GROUP),
            (sparse_bulk_kernel("odd", "trt", "fieldlam", "scalar", "f64"),
             sparse_generate.module_source("odd", "trt", "fieldlam", "scalar", "f64"),
             sparse_generate.GROUP)):
        path = Path(inspect.getfile(kernel.py_func))
        assert path == _loader.module_path(group, name, text)
        assert path.read_text() == text
    assert bulk_kernel("even", "bgk", "none", "scalar", "f64") is bulk_kernel("even", "bgk", "none", "scalar", "f64")
    assert (sparse_bulk_kernel("odd", "trt", "fieldlam", "scalar", "f64")
            is sparse_bulk_kernel("odd", "trt", "fieldlam", "scalar", "f64"))


def test_variant_lists():
    dense = _generate.variants()
    assert len(dense) == 2 * 2 * 3 * 2 * 2 * 2 + 2 * 2 * 2 * 2  # + TRT fieldlam
    assert sparse_generate.variants() == dense  # velocity output included
    with pytest.raises(KeyError):
        bulk_kernel("even", "bgk", "fieldlam", "scalar", "f64")
    with pytest.raises(KeyError):
        sparse_bulk_kernel("even", "trt", "field", "scalar", "f16")


FRESH = """
import numpy as np
from flow_lbm.sparse_kernels import sparse_bulk_kernel
k = sparse_bulk_kernel("even", "bgk", "none", "scalar", "f64")
f = [np.full(4, 1.0 / 19) for _ in range(19)]
runs = np.array([[0, 4, 0]], np.uint64)
offs = np.zeros((1, 19), np.uint64)
one = np.zeros(1)
k(*f, runs, offs, one, one, one, one, 1, 1.0, 1.0, 0.25, 0.0, 0.0, 0.0)
print(sum(float(x.sum()) for x in f))
"""


@pytest.mark.slow
def test_fresh_process_loads_from_numba_cache(tmp_path):
    """Two fresh processes on an empty numba cache and generated folder: the first compiles
    and saves, the second loads (NUMBA_DEBUG_CACHE)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), NUMBA_DEBUG_CACHE="1",
               NUMBA_NUM_THREADS="1", **{_loader.ENV_DIR: str(tmp_path / "gen")})
    logs = [subprocess.run([sys.executable, "-c", FRESH], env=env, cwd=REPO, capture_output=True,
                           text=True, check=True, timeout=300).stdout for _ in range(2)]
    assert "data saved" in logs[0] and "data loaded" not in logs[0]
    assert "data loaded" in logs[1] and "data saved" not in logs[1]
    assert abs(float(logs[1].split()[-1]) - 4.0) < 1e-12  # mass of 4 nodes at rest
