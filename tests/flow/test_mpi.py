"""MPI slab decomposition (flow_lbm.parallel): K = 1, 2, 3 ranks give the one-rank result.

Each mpiexec launch (``.venv/bin/mpiexec``, next to ``sys.executable``) runs a small driver on
several scenes; pytest kills it after a timeout, so a hang fails instead of blocking.
Tolerance: max |difference| <= 1e-12 in float64 for velocity, density and the gathered
population buffer (the decomposition does the same arithmetic, so in practice it is 0), and
1e-12 relative for the mass (a sum over ranks in another order).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flow_lbm.config import build_flow_case
from flow_lbm.parallel import DistributedFlowSolver, slab_bounds
from flow_lbm.scenes import build_scene

MPIEXEC = Path(sys.executable).with_name("mpiexec")
pytestmark = [pytest.mark.mpi, pytest.mark.timeout(300)]
if not MPIEXEC.is_file():  # pragma: no cover - the environment ships the mpich wheel
    pytestmark.append(pytest.mark.skip(reason="no mpiexec next to sys.executable"))

SCENES = {
    "duct_body_force": {"type": "duct", "resolution": 8, "re": 10.0, "length": 12},
    "duct_inlet": {"type": "duct", "resolution": 8, "re": 10.0, "drive": "inlet_outlet", "length": 16},
    "crossslot": {"type": "crossslot", "resolution": 6, "re": 10.0, "arm_length": 2.0},
    "periodic_box": {"type": "periodic_box", "resolution": 12, "re": 10.0},  # y, z periodic too
}
STEPS = 31  # odd: the state is in the even step's layout, the ghost planes matter

DRIVER = r'''
import json, sys
import numpy as np
from mpi4py import MPI
from flow_lbm.config import build_flow_case
from flow_lbm.parallel import DistributedFlowSolver
from flow_lbm import scenes

import functools
import flow_lbm.parallel
rank = MPI.COMM_WORLD.Get_rank()
for job in json.loads(open(sys.argv[1]).read()):
    if job.get("force_tau"):  # a duct with a force field and a relaxation time per node
        from flow_lbm.geometry import duct
        z = np.load(job["force_tau"])
        d = duct(7, 12, offset=0.3, periodic_x=True)
        s = DistributedFlowSolver(d.shape, 0.8, collision="bgk", solid=d.solid, boundary_links=d.links,
                                  periodic=d.periodic, body_force=(1e-5, 0, 0), force_field=True,
                                  tau_field=z["tau"])
        x0, x1 = s.bounds
        s.force[...] = z["force"][:, x0:x1]
    else:
        case = build_flow_case({"flow": {"collision": job.get("collision", "trt")},
                                "scene": job["scene"], "run": {"steps": 1}})
        if job.get("overlap", True):
            s = scenes.build_scene(case, comm=MPI.COMM_WORLD).solver  # what python -m flow_lbm does
        else:
            flow_lbm.parallel.solver_class = lambda *a, **k: functools.partial(DistributedFlowSolver, overlap=False)
            s = scenes.build_scene(case).solver
        assert isinstance(s, DistributedFlowSolver)
    target = s.interior_mass() * 1.001  # of the initial state, as in _serial_ops
    if "load" in job:
        z = np.load(job["load"])
        s.load_state({"populations": z["populations"], "time_step": z["time_step"]})
    for op in job.get("ops", [job.get("steps", 0)]):
        if op == "level":
            s.level_mass(target)
        elif op == "save":
            st = s.state_arrays()
            if rank == 0:
                np.savez(job["save"], populations=st["populations"], time_step=st["time_step"])
        else:
            s.step(op)
    u, rho, m = s.velocity(), s.density(), s.mass()
    st = s.state_arrays()
    if rank == 0:
        np.savez(job["out"], u=u, rho=rho, mass=m, populations=st["populations"],
                 time_step=st["time_step"], size=MPI.COMM_WORLD.Get_size())
'''


def _run(k, jobs, tmp_path, timeout=240):
    drv = tmp_path / "driver.py"
    drv.write_text(DRIVER)
    jf = tmp_path / f"jobs{k}.json"
    jf.write_text(json.dumps(jobs))
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    p = subprocess.run([str(MPIEXEC), "-n", str(k), sys.executable, "-m", "mpi4py", str(drv), str(jf)],
                       capture_output=True, text=True, timeout=timeout, env=env)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]


def _serial(scene, steps, collision="trt"):
    case = build_flow_case({"flow": {"collision": collision}, "scene": scene, "run": {"steps": 1}})
    s = build_scene(case).solver
    s.step(steps)
    return s


def _compare(res, ref):
    assert int(res["time_step"]) == ref.time_step
    assert np.abs(res["u"] - ref.velocity()).max() <= 1e-12
    assert np.abs(res["rho"] - ref.density()).max() <= 1e-12
    assert abs(float(res["mass"]) - ref.mass()) <= 1e-12 * ref.mass()
    assert np.abs(res["populations"] - ref.state_arrays()["populations"]).max() <= 1e-12


def test_slab_bounds():
    assert slab_bounds(10, 3) == [(0, 4), (4, 7), (7, 10)]
    assert slab_bounds(5, 1) == [(0, 5)]
    with pytest.raises(ValueError):
        slab_bounds(2, 3)


@pytest.mark.parametrize("overlap", [True, False])
@pytest.mark.parametrize("name", list(SCENES))
def test_one_rank_in_process_equals_flow_solver(name, overlap, monkeypatch):
    """K = 1 (in this process): the x ghosts by the exchange code (periodic onto itself for
    the body-force duct, with and without the overlapped step) instead of the solver's own
    ghost handling."""
    import functools

    case = build_flow_case({"flow": {"collision": "trt"}, "scene": SCENES[name], "run": {"steps": 1}})
    ref = build_scene(case).solver
    import flow_lbm.parallel

    monkeypatch.setattr(flow_lbm.parallel, "solver_class",
                        lambda *a, **k: functools.partial(DistributedFlowSolver, overlap=overlap))
    dist = build_scene(case).solver
    assert isinstance(dist, DistributedFlowSolver) and dist.size == 1 and dist.overlap is overlap
    for n in (STEPS, 2):  # an odd and then an even time step
        ref.step(n)
        dist.step(n)
        res = dict(u=dist.velocity(), rho=dist.density(), mass=dist.mass(),
                   populations=dist.state_arrays()["populations"], time_step=dist.time_step)
        _compare(res, ref)


def _force_tau_reference(tmp_path, steps):
    from flow_lbm.geometry import duct
    from flow_lbm.solver import FlowSolver

    rng = np.random.default_rng(20261213)
    d = duct(7, 12, offset=0.3, periodic_x=True)
    tau = 0.6 + 0.4 * rng.random(d.shape)
    force = 1e-5 * rng.standard_normal((3,) + d.shape)
    np.savez(tmp_path / "force_tau.npz", tau=tau, force=force)
    s = FlowSolver(d.shape, 0.8, collision="bgk", solid=d.solid, boundary_links=d.links,
                   periodic=d.periodic, body_force=(1e-5, 0, 0), force_field=True, tau_field=tau)
    s.force[...] = force
    s.step(steps)
    return s


LEVEL_OPS = [20, "level", 11, "level", "save", 6, "level", 3]  # levelled at odd and even steps


def _serial_ops(scene, ops, collision="trt"):
    case = build_flow_case({"flow": {"collision": collision}, "scene": scene, "run": {"steps": 1}})
    s = build_scene(case).solver
    target = s.interior_mass() * 1.001
    for op in ops:
        if op == "level":
            s.level_mass(target)
        elif op != "save":
            s.step(op)
    return s


@pytest.mark.slow  # 24 s cold; tests/flow/test_storage_decomposition.py runs K = 2, 3 by default
def test_k2_k3_equal_one_rank_and_restart_across_k(tmp_path):
    """K = 2 and 3 on the four scenes (K = 2 also with the blocking exchange, and a duct with a
    force field, a body force and a relaxation time per node, BGK); a state gathered from K = 2 restarts on K = 3 and on
    one rank, a one-rank state restarts on K = 3, all ending equal to the uninterrupted run."""
    refs = {name: _serial(sc, STEPS) for name, sc in SCENES.items()}
    refs["force_tau"] = _force_tau_reference(tmp_path, STEPS)
    # a one-rank state at an odd step for the K = 3 restart
    s1 = _serial(SCENES["crossslot"], 21)
    st = s1.state_arrays()
    np.savez(tmp_path / "dense21.npz", populations=st["populations"], time_step=st["time_step"])
    jobs2 = [{"scene": sc, "steps": STEPS, "out": str(tmp_path / f"{name}_2.npz")} for name, sc in SCENES.items()]
    jobs2.append({"scene": SCENES["crossslot"], "steps": 21, "out": str(tmp_path / "k2_21.npz")})
    jobs2 += [{"scene": sc, "steps": STEPS, "overlap": False, "out": str(tmp_path / f"{name}_2_blocking.npz")}
              for name, sc in SCENES.items()]
    jobs2.append({"force_tau": str(tmp_path / "force_tau.npz"), "steps": STEPS,
                  "out": str(tmp_path / "force_tau_2.npz")})
    # mass levelling (run_scene does it for velocity openings): global delta, local shift, a
    # state saved right after levelling at an odd step (ghost copies hold the shifted values)
    jobs2.append({"scene": SCENES["crossslot"], "ops": LEVEL_OPS, "save": str(tmp_path / "level_31.npz"),
                  "out": str(tmp_path / "level_2.npz")})
    _run(2, jobs2, tmp_path)
    jobs3 = [{"scene": sc, "steps": STEPS, "out": str(tmp_path / f"{name}_3.npz")} for name, sc in SCENES.items()]
    jobs3.append({"scene": SCENES["crossslot"], "steps": STEPS - 21, "load": str(tmp_path / "k2_21.npz"),
                  "out": str(tmp_path / "restart_from_k2.npz")})
    jobs3.append({"scene": SCENES["crossslot"], "steps": STEPS - 21, "load": str(tmp_path / "dense21.npz"),
                  "out": str(tmp_path / "restart_from_dense.npz")})
    jobs3.append({"scene": SCENES["crossslot"], "ops": LEVEL_OPS[5:], "load": str(tmp_path / "level_31.npz"),
                  "out": str(tmp_path / "level_restart_3.npz")})
    _run(3, jobs3, tmp_path)
    for k in (2, 3):
        for name in SCENES:
            res = np.load(tmp_path / f"{name}_{k}.npz")
            assert int(res["size"]) == k
            _compare(res, refs[name])
    for name in SCENES:
        _compare(np.load(tmp_path / f"{name}_2_blocking.npz"), refs[name])
    _compare(np.load(tmp_path / "force_tau_2.npz"), refs["force_tau"])
    lev = _serial_ops(SCENES["crossslot"], LEVEL_OPS)
    _compare(np.load(tmp_path / "level_2.npz"), lev)
    _compare(np.load(tmp_path / "level_restart_3.npz"), lev)
    for tag in ("restart_from_k2", "restart_from_dense"):
        _compare(np.load(tmp_path / f"{tag}.npz"), refs["crossslot"])
    # K = 2 state into the one-rank solver
    z = np.load(tmp_path / "k2_21.npz")
    case = build_flow_case({"flow": {"collision": "trt"}, "scene": SCENES["crossslot"], "run": {"steps": 1}})
    s = build_scene(case).solver
    s.load_state({"populations": z["populations"], "time_step": z["time_step"]})
    s.step(STEPS - 21)
    ref = refs["crossslot"]
    assert np.abs(s.velocity() - ref.velocity()).max() <= 1e-12
    assert np.abs(s.density() - ref.density()).max() <= 1e-12


def test_too_thin_slabs_are_refused():
    with pytest.raises(ValueError, match="thinner"):
        DistributedFlowSolver((6, 4, 4), 0.8, comm=_FakeComm(0, 2))


class _FakeComm:
    """Rank/size only (construction checks run before any message)."""

    def __init__(self, rank, size):
        self._r, self._s = rank, size

    def Get_rank(self):
        return self._r

    def Get_size(self):
        return self._s


def test_solver_class_picks_storage_and_decomposition():
    from runtime.errors import CaseError
    from flow_lbm.parallel import solver_class
    from flow_lbm.solver import FlowSolver
    from flow_lbm.sparse import SparseFlowSolver

    assert solver_class(None) is FlowSolver
    assert solver_class(None, "sparse") is SparseFlowSolver
    assert solver_class(None, "dense", _FakeComm(0, 1)) is FlowSolver
    dist = solver_class(None, "dense", _FakeComm(1, 2))
    assert dist.func is DistributedFlowSolver and dist.keywords["comm"].Get_size() == 2
    sparse_slabs = solver_class(None, "sparse", _FakeComm(0, 2))  # sparse slabs (test_storage_decomposition)
    assert sparse_slabs.func is DistributedFlowSolver and sparse_slabs.keywords["storage"] == "sparse"
    with pytest.raises(CaseError, match="storage"):
        solver_class(None, "csr")
