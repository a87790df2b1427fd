"""Test helper: real coupled runs started as a user starts them (``python -m coupler run``),
watched through their reports and killed or signalled from outside."""

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py

from coupler.launch import HEARTBEAT_S, run_processes

# the smallest scene that runs all three real solvers: flow with a viscosity contrast,
# a damaging viscoelastic membrane, transport across it; a frame every 3 steps
SCENE = """
[coupling]
steps = {steps}
scheme = "{scheme}"
checkpoint_every = {every}
plots = false
timeout_s = 300
[flow]
scene = "shear"
shape = [12, 10, 14]
shear_rate = 0.012
viscosity_ratio = 3.0
check_every = 3
output_every = 3
[membrane]
law = "skalak"
G_s = 5e-3
diagnostics_every = 3
output_every = 3
[membrane.mesh]
refinement = 1
radius = 3.0
center = [5.5, 4.5, 7.5]
[membrane.damage]
Y_D = 1e-8
Y_C = 1e-2
k_p = 0.05
[membrane.viscosity]
mu_s = 0.05
maxwell_time = 4.0
[transport]
diffusivity = 0.1
diffusivity_inside = 0.05
output_every = 3
"""


def write_scene(path: Path, steps: int, every: int, scheme: str = "serial") -> Path:
    path.write_text(SCENE.format(steps=steps, every=every, scheme=scheme))
    return path


def start(case: Path, out: Path, transport: str, *args) -> subprocess.Popen:
    """``python -m coupler run`` in its own session (its group id is its pid), reporting
    after every step."""
    env = dict(os.environ, **{HEARTBEAT_S: "0"})
    return subprocess.Popen([sys.executable, "-m", "coupler", "run", str(case), "--out",
                             str(out), "--transport", transport, "--quiet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)


def run(case: Path, out: Path, transport: str, *args, timeout: float = 240) -> str:
    proc = start(case, out, transport, *args)
    so, se = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, se[-3000:]
    return se


def reached(out: Path) -> int:
    """Steps every participant has completed, from their reports (-1 before the first)."""
    steps = []
    for p in out.glob(".participant.*.json"):
        try:
            steps.append(json.loads(p.read_text()).get("step"))
        except (OSError, ValueError):
            return -1
    return min((s for s in steps if s is not None), default=-1) if steps and None not in steps \
        else -1


def report(out: Path, role: str) -> dict:
    return json.loads((out / f".participant.{role}.json").read_text())


def wait_for_step(proc, out: Path, step: int, timeout: float = 120) -> int:
    """Wait until every participant has completed ``step`` steps; return the step seen."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = reached(out)
        if got >= step:
            return got
        assert proc.poll() is None, f"the run ended before step {step}: {proc.stderr.read()}"
        time.sleep(0.002)
    raise AssertionError(f"step {step} not reached in {timeout} s")


def wait_gone(pids, timeout: float = 5.0) -> float:
    """Seconds until none of ``pids`` runs (a zombie counts as gone); fails after timeout."""
    from coupler.launch import _alive

    t0 = time.monotonic()
    while any(_alive(p) for p in pids):
        assert time.monotonic() - t0 < timeout, [p for p in pids if _alive(p)]
        time.sleep(0.01)
    return time.monotonic() - t0


def kill_everything(proc) -> list:
    """``kill -9`` of the launcher's group and of every process of its run at once."""
    pids = run_processes(proc.pid) + [proc.pid]
    os.killpg(proc.pid, signal.SIGKILL)
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.communicate(timeout=10)
    return pids


def check_readable(out: Path) -> dict:
    """Every dataset of every ``*.h5`` in ``out`` reads, every HDF item of each XDMF index is
    in its file with the shape given; returns ``{file name: frames}``."""
    frames = {}
    for h5 in sorted(out.glob("*.h5")):
        with h5py.File(h5, "r") as f:
            f.visititems(lambda k, v: v[...] if isinstance(v, h5py.Dataset) else None)
            frames[h5.name] = len(f["fields"]) if "fields" in f else \
                len([k for k in f.get("mesh", {}) if k.isdigit()])
        xdmf = h5.with_suffix(".xdmf")
        if xdmf.exists():
            with h5py.File(h5, "r") as f:
                for item in ET.parse(xdmf).getroot().iter("DataItem"):
                    if item.get("Format") == "HDF":
                        path = item.text.split(":", 1)[1]
                        dims = tuple(int(d) for d in item.get("Dimensions").split())
                        assert f[path].shape == dims, (xdmf.name, path)
    return frames
