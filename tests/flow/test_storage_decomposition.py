"""Storage x decomposition: one scene, every combination of {dense, sparse} storage and {one
process, slabs on one rank, slabs on 2 and 3 MPI ranks}, against the dense one-process solver.

The scene: a square duct (7 across, 15 long) with Bouzidi walls at offset 0.3, a velocity
inlet (the duct profile) and a pressure outlet along x, a seeded random force field and a
relaxation time per node, TRT with the membrane's second magic parameter on a box
(``force_magic``), 25 steps (odd: the state in the even step's layout, the exchanged ghost
planes matter), the collision's velocity of the last step (``velocity_out``) and the box
velocity. Tolerance: bitwise (``np.array_equal``) for the fields, the populations and the
collision's velocity: every combination does the same arithmetic on the same values in the
same order; the mass to 1e-12 relative (a sum over ranks, in another order). A sparse-slab
state restarts bitwise with the same number of ranks.

The MPI launches (``mpiexec`` of the mpich wheel next to ``sys.executable``) are marked
``mpi`` and killed after a timeout, so a hang fails instead of blocking. The command line on
sparse slabs (checkpoint, restart on the same ranks, refusal on another number) is ``slow``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flow_lbm.boundaries import Inlet, Outlet
from flow_lbm.geometry import duct
from flow_lbm.parallel import DistributedFlowSolver, make_solver

MPIEXEC = Path(sys.executable).with_name("mpiexec")
STEPS = 25
BOX = ((5, 9), (2, 5), (1, 6))


def build(storage, decomposition, comm=None):
    """The scene's solver: ``decomposition`` "single" (make_solver, one process) or "slabs"
    (:class:`DistributedFlowSolver` over ``comm``, one rank without it)."""
    rng = np.random.default_rng(20261216)
    d = duct(7, 15, offset=0.3, periodic_x=False)
    prof = d.profile(1e-5, (0.8 - 0.5) / 3)
    v = np.zeros((3, 7, 7))
    v[0] = prof
    tau = 0.6 + 0.4 * rng.random(d.shape)
    force = 1e-5 * rng.standard_normal((3,) + d.shape)
    kw = dict(collision="trt", solid=d.solid, boundary_links=d.links, periodic=d.periodic,
              inlets=(Inlet(0, "low", v),), outlets=(Outlet(0, "high", 1.0),),
              body_force=(2e-6, 0.0, 0.0), force_field=True, tau_field=tau, force_magic=1.9)
    if decomposition == "single":
        s = make_solver(d.shape, 0.8, storage=storage, **kw)
        s.force[...] = force
    else:
        s = DistributedFlowSolver(d.shape, 0.8, storage=storage, comm=comm, **kw)
        x0, x1 = s.bounds
        s.force[...] = force[:, x0:x1]
    s.set_force_magic_box(BOX, margin=1)
    return s


def run(s):
    """25 steps of ``s``; the fields every combination must agree on."""
    u_out = np.zeros((3,) + s.shape)
    s.step(STEPS - 1)
    s.step(1, velocity_out=u_out)
    box = np.zeros((3,) + s.shape)
    s.velocity_box(box, ((0, 6), (0, 7), (0, 7)))  # reaches the inlet face
    return {"u": s.velocity(), "rho": s.density(), "populations": s.populations(), "u_out": u_out,
            "box": box, "mass": np.array(s.mass()), "interior_mass": np.array(s.interior_mass())}


DRIVER = r'''
import json, sys
import numpy as np
from mpi4py import MPI
sys.path.insert(0, sys.argv[2])
from tests.flow.test_storage_decomposition import build, run
comm = MPI.COMM_WORLD
job = json.loads(sys.argv[1])
for storage in ("dense", "sparse"):
    s = build(storage, "slabs", comm)
    res = run(s)
    st = s.state_arrays()  # restart with the same ranks: 4 more steps either way
    s.step(4)
    u4 = s.velocity()
    t = build(storage, "slabs", comm)
    t.load_state(comm.bcast(st if comm.Get_rank() == 0 else None, root=0))
    t.step(4)
    res["restart_diff"] = np.array(float(np.abs(t.velocity() - u4).max()))
    res["size"] = np.array(comm.Get_size())
    if comm.Get_rank() == 0:
        np.savez(job["out"] + f"_{storage}.npz", **res)
'''


@pytest.fixture(scope="module")
def reference():
    return run(build("dense", "single"))


def _compare(res, ref):
    for k in ("u", "rho", "populations", "u_out", "box"):
        assert np.array_equal(res[k], ref[k]), k
    assert abs(float(res["mass"]) / float(ref["mass"]) - 1) <= 1e-12
    assert abs(float(res["interior_mass"]) / float(ref["interior_mass"]) - 1) <= 1e-12


def test_reference_is_not_trivial(reference):
    u = reference["u"]
    assert np.abs(u[0]).max() > 1e-4 and np.abs(u[1:]).max() > 1e-7  # flow and the force's swirl
    assert np.isfinite(reference["populations"]).all()


@pytest.mark.parametrize("storage", ["dense", "sparse"])
@pytest.mark.parametrize("decomposition", ["single", "slabs"])
def test_one_process_equals_dense_single(reference, storage, decomposition):
    s = build(storage, decomposition)
    assert s.storage == storage
    _compare(run(s), reference)
    if decomposition == "slabs":  # a checkpoint of the slabs restarts bitwise
        st = s.state_arrays()
        s.step(4)
        t = build(storage, decomposition)
        t.load_state(st)
        t.step(4)
        assert np.array_equal(t.velocity(), s.velocity())


@pytest.mark.mpi
@pytest.mark.timeout(300)
@pytest.mark.skipif(not MPIEXEC.is_file(), reason="no mpiexec next to sys.executable")
@pytest.mark.parametrize("ranks", [2, 3])
def test_mpi_slabs_equal_dense_single(reference, tmp_path, ranks):
    """Both storages in one launch per rank count (the launch is the cost)."""
    drv = tmp_path / "driver.py"
    drv.write_text(DRIVER)
    out = tmp_path / "res"
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    job = json.dumps({"out": str(out)})
    p = subprocess.run([str(MPIEXEC), "-n", str(ranks), sys.executable, "-m", "mpi4py", str(drv), job, root],
                       capture_output=True, text=True, timeout=240, env=env, cwd=root)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    for storage in ("dense", "sparse"):
        res = dict(np.load(f"{out}_{storage}.npz"))
        assert int(res["size"]) == ranks
        _compare(res, reference)
        assert float(res["restart_diff"]) == 0.0, storage


CLI_CASE = """
[flow]
collision = "trt"
[scene]
type = "crossslot"
resolution = 6
re = 10.0
arm_length = 2.0
[run]
steps = 200
check_every = 50
output_every = 100
checkpoint_every = 75
"""


@pytest.mark.mpi
@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.skipif(not MPIEXEC.is_file(), reason="no mpiexec next to sys.executable")
def test_cli_sparse_slabs_restart_and_refuse_another_rank_count(tmp_path):
    """``mpiexec -n 2 python -m mpi4py -m flow_lbm CASE --storage sparse``: stopped at step 100
    and restarted on 2 ranks, the fields equal the one-process sparse run bitwise; a restart on
    3 ranks is refused with exit status 2 and a one-line ``restart:`` error."""
    import h5py

    from flow_lbm.__main__ import main

    case = tmp_path / "case.toml"
    case.write_text(CLI_CASE)
    assert main([str(case), "--out", str(tmp_path / "one"), "--quiet", "--storage", "sparse"]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    base = [sys.executable, "-m", "mpi4py", "-m", "flow_lbm", str(case), "--out", str(tmp_path / "two"),
            "--quiet", "--storage", "sparse"]

    def launch(k, *extra):
        return subprocess.run([str(MPIEXEC), "-n", str(k), *base, *extra], capture_output=True, text=True,
                              timeout=180, env=env)

    for k, extra in ((2, ("--stop-at", "100")), (2, ("--restart",))):
        p = launch(k, *extra)
        assert p.returncode == 0, p.stderr[-3000:]
    p = launch(3, "--restart")
    assert p.returncode == 2 and "error: restart: the state holds 2 sparse slabs" in p.stderr

    def fields(h5):
        with h5py.File(h5, "r") as f:
            return {f"{s}/{n}": d[...] for s in f["fields"] for n, d in f["fields"][s].items()}

    fa, fb = fields(tmp_path / "one" / "flow.h5"), fields(tmp_path / "two" / "flow.h5")
    assert sorted(fa) == sorted(fb) and len(fa) >= 6
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k
