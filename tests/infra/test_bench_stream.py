"""The benchmark helpers behind the figures in bench/results: the recorded thread count is the
one a solver's step ran with, the pattern ceilings count the bytes of the kernels they stand
for, and the headline mean is a geometric mean."""

import importlib.util
import math
import os
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

import transport_lbm.solver as transport_solver
from transport_lbm.solver import TransportSolver

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def stream():
    # under the name the benchmarks import it by: numba's on-disk cache of its kernels is
    # shared with them and keyed on the module
    spec = importlib.util.spec_from_file_location("_stream", ROOT / "bench" / "_stream.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_stream"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_thread_probe_records_what_the_step_ran_with(stream):
    # above SMALL_DOMAIN the solver's default is numba's full count; threads=1 must win over it
    # and over the caller's own setting
    shape = (80, 60, 50)
    assert np.prod(shape) > TransportSolver.SMALL_DOMAIN
    probe = stream.ThreadProbe(transport_solver)
    try:
        saved = numba.get_num_threads()
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        s = TransportSolver(shape, 0.05, collision="bgk", check_interval=0, threads=1)
        probe.take()
        s.step(1)
        assert probe.take() == [1]
        s = TransportSolver(shape, 0.05, collision="bgk", check_interval=0)
        s.step(1)
        assert probe.take() == [numba.config.NUMBA_NUM_THREADS]
        assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
    finally:
        probe.close()
        numba.set_num_threads(saved)
    assert transport_solver.numba_threads.__module__ == "runtime.numba_env"


def test_pattern_bytes_and_planes(stream):
    # bytes per node as the kernels move them: AA in place 2 x 19, two-buffer with write-allocate
    # 3 x 19, D3Q7 pull 7 + 7 + 7 + 4 (+ a uint8 mask for the hybrid)
    m = 1000
    for name, dtype, want in (("inplace19", np.float64, 304), ("copy19", np.float32, 228),
                              ("pull7", np.float64, 200), ("pull7_mask", np.float32, 101)):
        p = stream.Pattern(name, m, dtype)
        assert p.bytes_per_node == want
        assert p.mlups() > 0 and p.mlups(3) > 0
        # the two-buffer patterns swap read and written planes between passes, as the steps do
        # (a working set in the last-level cache then stays there for pattern and kernel alike)
        if name == "inplace19":
            assert len(p.args) == 1
        else:
            n_read = 19 if name == "copy19" else 7
            first, second = p.args
            assert all(x is y for x, y in zip(second[:n_read], first[n_read:2 * n_read]))
            assert all(x is y for x, y in zip(second[n_read:2 * n_read], first[:n_read]))
    pl = stream.planes(19, 4096, np.float64)
    starts = sorted(a.ctypes.data % 4096 for a in pl)
    assert len(set(starts)) == 19  # staggered: not all on the same cache sets
    assert all(a.shape == (4096,) and np.all(a == 1) for a in pl)
    # the in-place pattern scales its planes in place (and leaves them as they were for s = 1)
    a = stream.planes(19, 64, np.float64)
    stream._inplace19(*a, 2.0)
    assert all(np.all(x == 2.0) for x in a)


def test_geomean(stream):
    assert stream.geomean([1.0, 4.0, 16.0]) == pytest.approx(4.0, rel=1e-14)
    assert stream.geomean([2.0]) == pytest.approx(2.0, rel=1e-14)
    assert stream.geomean([]) is None
    assert stream.geomean([0.5, 2.0]) == pytest.approx(1.0, rel=1e-14)
    assert not math.isclose(stream.geomean([1.0, 3.0]), 2.0)


def test_machine_records_cpu_model(stream):
    info = stream.machine()
    assert isinstance(info["cpu_model"], str) and info["cpu_model"]
    assert len(info["load_average"]) == 3


def test_busy_cores_sees_a_spinning_thread_and_the_note_follows(stream):
    # the load average trails by minutes; busy_cores is the load over its own window: a thread
    # spinning through it keeps one core busy (other load on the machine only adds to that)
    import threading
    import time

    stop = threading.Event()

    def spin():
        while not stop.is_set():
            pass

    t = threading.Thread(target=spin)
    t.start()
    try:
        time.sleep(0.05)
        busy = stream.busy_cores(0.5)
    finally:
        stop.set()
        t.join()
    if busy is None:
        pytest.skip("no /proc/stat")
    assert 0.7 <= busy <= (os.cpu_count() or 1) + 1e-9
    assert stream.load_note({"busy_cores": 0.1, "cpus": 2}) is None
    assert stream.load_note({"busy_cores": None, "cpus": 2}) is None
    assert "1.2 of 2 cores busy" in stream.load_note({"busy_cores": 1.2, "cpus": 2})
