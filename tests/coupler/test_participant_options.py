"""Options of the coupled participants chosen through case keys, in a case given in groups.

The Re 40 cross-slot case (cases/paper/re40.toml) at 16 across with a 66-node mesh, arms of 2 l,
the cell starting 1 l from the inlet and run to t U/l = 0.5 (228 coupled steps after 145 of
spin-up): each option of ``flow.precision``, ``transport.precision``,
``transport.membrane_scheme``, ``membrane.backend``, ``flow.collision`` and ``flow.kernel``
runs, is the one the participant uses, and stays within a stated distance of the default run
(float64, link_flux, numba, TRT, peskin4) on D_XZ(t) (largest difference over the run), c-bar
at the end (relative) and d-bar at the end. Measured distances (the bounds below keep a margin
of about 10 for precision and back-ends, 2 for the method changes):

=========================  ===========  ================  ==========
option                     max dD_XZ    c-bar (relative)  d-bar
=========================  ===========  ================  ==========
flow + transport float32   6.5e-7       9.1e-6            1.1e-6
flow float32               6.5e-7       9.2e-6            1.1e-6
transport float32          0 (exact)    1.3e-7            0 (exact)
membrane skfem             3.1e-15      3.6e-14           2.8e-15
transport gradient         0 (exact)    0.449             0 (exact)
flow bgk                   0.029        0.033             0.023
kernel cosine4             2.8e-4       6.3e-5            3.6e-4
kernel roma3               6.3e-3       0.399             0.046
kernel linear2             0.0146       0.637             0.075
=========================  ===========  ================  ==========

(The transport does not act on the flow or the membrane, so its options leave D_XZ and d-bar
bit for bit.) A float32 flow also works on the cached spin-up, the coarse spin-up, a restart
and MPI slabs (to float32 round-off there); an invalid value is a CaseError naming the dotted
key. The runs in float32 and with BGK are slow tests: they compile kernel variants that no
other default test needs; by default a float32 solver is built and checked.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.launch import run_case
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from flow_lbm.participant import FlowParticipant
from runtime.checkpoint import load_checkpoint
from runtime.errors import CaseError
from tests.coupler.test_restart import assert_same_run
from tests.coupler.test_scene_groups import _paper

#: The tiny groups case: Re 40 at 16 across (Pe 10: the shipped 20 is refused at 16 across).
TINY = dict(nodes_across=16, refinement=2, spinup=0.5, pe=10.0, arm_length=2.0, start=1.0,
            t_end=0.5)


def _data(tables: dict, **case) -> dict:
    """The tiny case with ``tables`` = ``{role: {key: value}}`` added to the participants'."""
    data = _paper("re40", **{**TINY, **case})
    for role in ("flow", "membrane", "transport"):
        data[role]["output_every"] = 0
    data["membrane"]["diagnostics_every"] = 1
    data["coupling"].update(checkpoint_every=0, plots=False)
    for role, keys in tables.items():
        data[role].update(keys)
    return data


@functools.lru_cache(maxsize=None)
def _run(options: str):
    """Participants (by role), diagnostics series and case of the tiny case with ``options``
    (JSON of ``{role: {key: value}}``), run in-process; cached for the module."""
    case = case_from_dict(_data(json.loads(options)))
    ps = [create(r, case) for r in case.roles]
    diag = {}
    for res in run_inprocess(ps, case.coupling.steps, "serial"):
        diag.update({k: np.asarray(v) for k, v in res.diagnostics.items()})
    return {p.role: p for p in ps}, diag, case


def _float32_flow(p, case):
    s = p["flow"].solver
    assert s.dtype == np.float32 and s.state_arrays()["populations"].dtype == np.float32
    assert s.force.dtype == np.float32
    # the interface fields stay float64
    assert p["flow"].u.dtype == np.float64 and p["flow"].un.dtype == np.float64


def _float32_transport(p, case):
    assert p["transport"].solver.dtype == np.float32


def _both_float32(p, case):
    _float32_flow(p, case)
    _float32_transport(p, case)


def _gradient(p, case):
    assert case.sections["transport"]["membrane_scheme"] == "gradient"
    assert p["transport"].solver._membrane.name == "gradient"


def _skfem(p, case):
    m = p["membrane"].membrane
    assert m.backend == "skfem" and m._skfem is not None


def _bgk(p, case):
    assert p["flow"].solver.collision == "bgk"
    assert p["flow"].cfg.resolved_membrane_magic is None  # the TRT Lambda region is TRT's


def _kernel(name):
    def check(p, case):
        assert p["flow"].support.kernel.name == name
    return check


# (tables, check that the option is used, bounds on (max |dD_XZ|, |dc|/c, |dd|) against the
# default run, lower bounds for the method changes: they must change the result)
OPTIONS = {
    "float32": ({"flow": {"precision": "float32"}, "transport": {"precision": "float32"}},
                _both_float32, (1e-5, 1e-4, 1e-5), None),
    "flow-float32": ({"flow": {"precision": "float32"}}, _float32_flow, (1e-5, 1e-4, 1e-5), None),
    "transport-float32": ({"transport": {"precision": "float32"}}, _float32_transport,
                          (0.0, 1e-5, 0.0), None),
    "skfem": ({"membrane": {"backend": "skfem"}}, _skfem, (1e-12, 1e-12, 1e-12), None),
    "gradient": ({"transport": {"membrane_scheme": "gradient"}}, _gradient, (0.0, 0.6, 0.0),
                 (0.0, 0.3, 0.0)),
    "bgk": ({"flow": {"collision": "bgk"}}, _bgk, (0.06, 0.07, 0.05), (1e-3, 1e-3, 1e-3)),
    "roma3": ({"flow": {"kernel": "roma3"}}, _kernel("roma3"), (0.013, 0.8, 0.09),
              (1e-3, 0.1, 1e-2)),
    "cosine4": ({"flow": {"kernel": "cosine4"}}, _kernel("cosine4"), (6e-4, 1.3e-4, 7e-4),
                (1e-5, 1e-6, 1e-5)),
    "linear2": ({"flow": {"kernel": "linear2"}}, _kernel("linear2"), (0.03, 0.9, 0.15),
                (1e-3, 0.1, 1e-2)),
}
#: Slow: the float32 and BGK runs compile kernel variants no other default test needs (from a
#: cold cache 3 to 6 minutes on 2 busy cores); the other kernels are more of the same.
SLOW = {"float32", "flow-float32", "transport-float32", "bgk", "cosine4", "linear2"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n
                                  for n in OPTIONS])
def test_option_runs_is_used_and_stays_near_the_default(name):
    tables, used, upper, lower = OPTIONS[name]
    ref_p, ref, _ = _run("{}")
    p, got, case = _run(json.dumps(tables))
    used(p, case)
    assert p["flow"].step_count == ref_p["flow"].step_count == case.coupling.steps
    assert ref["transport.c_inside"][-1] > 1e-3 and ref["membrane.d_mean"][-1] > 0.05
    dist = (float(np.abs(got["membrane.D_xz"] - ref["membrane.D_xz"]).max()),
            abs(got["transport.c_inside"][-1] / ref["transport.c_inside"][-1] - 1.0),
            abs(got["membrane.d_mean"][-1] - ref["membrane.d_mean"][-1]))
    for what, d, hi, lo in zip(("D_XZ", "c-bar", "d-bar"), dist, upper,
                               lower or (None,) * 3):
        assert d <= hi, (what, d, hi)
        if lo:
            assert d > lo, (what, d, lo)


@pytest.mark.parametrize("storage", ["sparse", "dense"])
def test_float32_reaches_the_flow_solver(storage):
    """flow.precision = "float32" in the groups case: a float32 solver of either storage
    (populations and force field), the interface fields declared float64."""
    case = case_from_dict(_data({"flow": {"precision": "float32", "storage": storage}}))
    assert case.sections["flow"]["precision"] == "float32"
    flow = create("flow", case)
    s = flow._build(1)
    assert s.storage == storage and s.dtype == np.float32 and s.force.dtype == np.float32
    assert s.state_layout()[1] == np.float32
    writes = flow.declare().writes
    assert writes["flow.velocity"][1] == writes["membrane.velocities"][1] == "float64"


@pytest.mark.parametrize("role, key, value", [
    ("flow", "precision", "float16"),
    ("flow", "collision", "mrt"),
    ("flow", "kernel", "gauss"),
    ("transport", "membrane_scheme", "exact"),
    ("transport", "membrane_refill", "cubic"),
    ("transport", "precision", "half"),
    ("membrane", "backend", "petsc"),
])
def test_invalid_option_names_the_key(role, key, value, tmp_path):
    """Refused before anything runs or is written."""
    with pytest.raises(CaseError, match=rf"^{role}\.{key}: "):
        case = case_from_dict(_data({role: {key: value}}))
        run_case(case, tmp_path / "run", transport="inprocess", progress=False)
    assert not (tmp_path / "run").exists()


def _crossslot(**kw):
    return {"scene": "crossslot", "resolution": 8, "arm_length": 1.0, "u_mean": 0.02,
            "tau": 0.8, "spinup_steps": 21, "check_every": 5, **kw}


def _spun(section):
    p = FlowParticipant(section)
    p.solver = s = p._build(1)
    p.mass_target = s.interior_mass() if p._levels_mass(s) else None
    p.background = p._spin_up()
    return p


@pytest.mark.slow  # compiles the cross-slot's float32 kernels for this test alone
def test_float32_background_is_cached_under_its_own_key(tmp_path):
    """The spun-up float32 flow is saved, loads back bit for bit (float32 populations), and
    a float64 run with the same cache folder spins up under another key."""
    sec = _crossslot(background="on", background_dir=str(tmp_path), precision="float32")
    first = _spun(sec)
    assert first.background["status"] == "saved"
    again = _spun(sec)
    assert again.background["status"] == "loaded"
    a, b = first.solver.state_arrays(), again.solver.state_arrays()
    assert b["populations"].dtype == np.float32
    assert np.array_equal(a["populations"], b["populations"])
    assert first.background_key()["precision"] == "float32"
    double = _spun({**sec, "precision": "float64"})
    assert double.background["status"] == "saved"
    assert double.background["key"] != first.background["key"]
    # float32 against float64 after the spin-up: max |du| / max |u| (measured 3.1e-6; the
    # float32 rounding of rho ~ 1 is 6e-8, 1.3e-6 of the fastest speed 0.047)
    du = np.abs(first.solver.velocity() - double.solver.velocity()).max()
    assert du < 3e-5 * np.abs(double.solver.velocity()).max()


@pytest.mark.slow  # compiles the cross-slot's float32 kernels for this test alone
def test_float32_coarse_spinup():
    """flow.spinup_coarse with float32 (the coarse lattice in float32 too): within 3e-5 of the
    float64 one, relative to the fastest speed (measured 1.9e-6)."""
    sec = {"scene": "crossslot", "resolution": 16, "arm_length": 1.0, "u_mean": 0.02,
           "tau": 1.1, "spinup_steps": 200, "spinup_coarse": 20, "check_every": 100,
           "background": "off"}
    single = _spun({**sec, "precision": "float32"})
    double = _spun(sec)
    assert single.solver.dtype == np.float32 and single.solver.time_step == 20
    u1, u2 = single.solver.velocity(), double.solver.velocity()
    assert np.abs(u2).max() > 0.01
    assert np.abs(u1 - u2).max() < 3e-5 * np.abs(u2).max()


@pytest.mark.parametrize("precision", [
    "float64", pytest.param("float32", marks=pytest.mark.slow)])  # float32: its own kernels
def test_restart_is_bitwise(tmp_path, precision):
    """Flow and transport in ``precision`` checkpointed at an odd solver step (145 + 20) and
    restarted: the run in one go, bit for bit (float32 checkpoints hold float32 populations),
    with the transport window following the cell (its Dirichlet layer restored as saved, not
    reset at the velocity the restarted flow starts from: that changed the total solute by
    9e-7 relative after 20 steps)."""
    tables = {"flow": {"precision": precision, "output_every": 10},
              "transport": {"precision": precision, "output_every": 10}}

    def case(steps):
        data = _data(tables)
        data["coupling"].update(checkpoint_every=20)
        return case_from_dict(data, steps=steps)

    full = run_case(case(40), tmp_path / "full", transport="inprocess", progress=False)
    run_case(case(20), tmp_path / "rs", transport="inprocess", progress=False)
    arrays, _ = load_checkpoint(tmp_path / "rs" / "checkpoints", "flow")
    assert int(arrays["state.solver.time_step"]) % 2 == 1
    assert arrays["state.solver.populations"].dtype == np.dtype(precision)
    rs = run_case(case(40), tmp_path / "rs", transport="inprocess", progress=False, restart=True)
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs")


#: Run by 2 ranks: ``driver.py OUT ROOT`` writes OUT_<storage>.npz of :func:`float32_state`.
DRIVER = r'''
import sys
import numpy as np
from mpi4py import MPI
sys.path.insert(0, sys.argv[2])
from tests.coupler.test_participant_options import float32_state
for storage in ("dense", "sparse"):
    res = float32_state(storage, MPI.COMM_WORLD)
    if MPI.COMM_WORLD.Get_rank() == 0:
        np.savez(f"{sys.argv[1]}_{storage}.npz", **res)
'''
MPIEXEC = Path(sys.executable).with_name("mpiexec")


def float32_state(storage, comm=None, steps=8):
    """The flow's interface fields after ``steps`` steps of the float32 flow of
    tests/coupler/test_flow_storage.py's case (flow on the ranks of ``comm``)."""
    from tests.coupler.test_flow_storage import CASE

    data = tomllib.loads(CASE.format(storage=storage))
    data["coupling"]["checkpoint_every"] = 0
    for role in ("flow", "membrane", "transport"):
        data[role]["output_every"] = 0
    data["flow"]["precision"] = "float32"
    case = case_from_dict(data, steps=steps)
    ps = [create(r, case) for r in case.roles]
    flow = next(p for p in ps if p.role == "flow")
    flow.comm = comm
    run_inprocess(ps, steps, "serial")
    s = flow.solver
    return {"u": np.array(flow.u), "un": np.array(flow.un), "dtype": np.array(str(s.dtype)),
            "velocity": s.velocity(), "size": np.array(1 if comm is None else comm.Get_size())}


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.timeout(300)
@pytest.mark.skipif(not MPIEXEC.is_file(), reason="no mpiexec next to sys.executable")
def test_float32_flow_in_mpi_slabs_equals_one_process(tmp_path):
    """The float32 flow in MPI slabs over 2 ranks (dense and sparse): float32 slabs, and the
    one-process fields to float32 round-off, 1e-5 of the largest value. Not bit for bit as in
    float64: one process interpolates the membrane velocities from the velocity box kernel,
    which sums the float32 populations in float32, the slabs from ``velocity()``, which sums
    them in float64. Measured after 8 steps (dense and sparse alike): 3.5e-7 on
    flow.velocity, 7.2e-8 on the membrane velocities, 2.2e-7 on the velocity field."""
    (tmp_path / "driver.py").write_text(DRIVER)
    root, out = str(Path(__file__).resolve().parents[2]), str(tmp_path / "res")
    p = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py",
                        str(tmp_path / "driver.py"), out, root], capture_output=True, text=True,
                       timeout=240, cwd=root,
                       env={**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    for storage in ("dense", "sparse"):
        ref = float32_state(storage)
        res = dict(np.load(f"{out}_{storage}.npz"))
        assert int(res["size"]) == 2 and str(res["dtype"]) == "float32" == str(ref["dtype"])
        for k in ("u", "un", "velocity"):
            err = np.abs(res[k] - ref[k]).max() / np.abs(ref[k]).max()
            assert err < 1e-5, (storage, k, err)
