"""In-process participants compute at the same time: every solver kernel releases the GIL, and
where numba's threading layer cannot take parallel launches from several threads the
participants take turns instead of aborting the process."""

import importlib
import os
import pkgutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

import coupler.transports.inprocess as inprocess
from coupler.toy import ToyFlow, ToyMembrane, ToyTransport
from flow_lbm.kernels import bulk_kernel
from flow_lbm.sparse_kernels import sparse_bulk_kernel

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("flow_lbm", "membrane_fem", "transport_lbm", "runtime", "coupler")


def _dispatchers():
    """Every numba kernel defined at module level in the solver packages."""
    found = {}
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        mods = [pkg] + [importlib.import_module(m.name) for m in
                        pkgutil.walk_packages(pkg.__path__, f"{name}.")
                        if not m.name.endswith("__main__")]
        for mod in mods:
            for attr, obj in vars(mod).items():
                if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                    found[f"{mod.__name__}.{attr}"] = obj
    return found


def test_every_solver_kernel_releases_the_gil():
    kernels = _dispatchers()
    assert len(kernels) > 80  # the walk found the kernels (96 at module level)
    holding = sorted(k for k, d in kernels.items() if not d.targetoptions.get("nogil"))
    assert holding == []


@pytest.mark.parametrize("getter", [bulk_kernel, sparse_bulk_kernel])
def test_generated_bulk_kernels_release_the_gil(getter):
    kernel = getter("even", "trt", "field", "field", "f64", velocity=True)
    assert isinstance(kernel, CPUDispatcher)
    assert kernel.targetoptions.get("nogil") is True


class _Probe:
    """Counts how many participants are inside a call at once."""

    def __init__(self):
        self.lock = threading.Lock()
        self.inside = 0
        self.most = 0

    def enter(self):
        with self.lock:
            self.inside += 1
            self.most = max(self.most, self.inside)

    def leave(self):
        with self.lock:
            self.inside -= 1


def _tracked(cls, probe):
    class Tracked(cls):
        def advance(self, stage, step, inputs):
            probe.enter()
            try:
                time.sleep(0.01)  # releases the GIL: without a lock the others run meanwhile
                return super().advance(stage, step, inputs)
            finally:
                probe.leave()
    return Tracked


@pytest.mark.parametrize("threadsafe", [True, False])
def test_participants_overlap_unless_the_threading_layer_forbids_it(monkeypatch, threadsafe):
    """Under the concurrent scheme, participants' stages overlap in time; when the threading
    layer is not threadsafe (workqueue), one lock makes them take turns, with the same
    results."""
    monkeypatch.setattr(inprocess, "parallel_launch_is_threadsafe", lambda: threadsafe)
    probe = _Probe()
    parts = [_tracked(c, probe)({}) for c in (ToyMembrane, ToyFlow, ToyTransport)]
    res = inprocess.run_inprocess(parts, 12, "concurrent")
    if threadsafe:
        assert probe.most >= 2
    else:
        assert probe.most == 1
    plain = inprocess.run_inprocess([ToyMembrane({}), ToyFlow({}), ToyTransport({})], 12,
                                    "concurrent")
    for a, b in zip(res, plain):
        assert a.diagnostics == b.diagnostics


@pytest.mark.parametrize("layer", ["workqueue", "default"])
def test_the_threading_layer_is_read_from_numba(layer):
    """workqueue is refused, whichever layer numba's default picks on this machine is judged
    by what it is (omp or tbb where their libraries load, workqueue where neither does)."""
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer)
    code = ("import numba; from coupler.transports.inprocess import "
            "parallel_launch_is_threadsafe as f; print(f(), numba.threading_layer())")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] == str(out[1] != "workqueue")
    if layer == "workqueue":
        assert out == ["False", "workqueue"]
