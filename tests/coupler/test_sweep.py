"""The sweep driver (``cellflow sweep``, coupler.sweep) on toy cases: a 2 x 2 sweep runs every
point once and tabulates the toy's analytic damage; a sweep cut short (``--max-points``, a
failing point, SIGTERM) and continued with ``--restart`` runs only what is missing, never a
completed point again, and continues a half-done point from its checkpoint to the result of a
straight run, bitwise; bad keys and values are refused before anything is written."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coupler.__main__ import main
from coupler.config import load_case
from runtime.errors import CaseError
from coupler.launch import run_case
from runtime.output import read_diagnostics
from coupler.sweep import dump_toml, parse_values, plan_sweep, point_name
from tests.coupler.h5files import h5_datasets

ROOT = Path(__file__).resolve().parents[2]


def rows(out: Path) -> list:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def runs(out: Path, name: str) -> list:
    return json.loads((out / name / "point.json").read_text())["runs"]


def stamp(out: Path, name: str) -> int:
    return (out / name / "run" / "summary.json").stat().st_mtime_ns


def test_parse_values_and_names():
    assert parse_values("0.1,0.2,4") == [0.1, 0.2, 4]
    assert parse_values("trt,bgk") == ["trt", "bgk"]
    assert parse_values("[1, 2], [3, 4]") == [[1, 2], [3, 4]]
    assert point_name({"case.ca": 0.1, "case.eta": 10.0}) == "ca=0.1_eta=10"
    assert point_name({"flow.tau": 0.6, "transport.tau": 0.7}) == "flow.tau=0.6_transport.tau=0.7"
    data = {"a": 1, "case": {"x": [1.5, 2.0], "s": "q\"", "sub": {"k.k": True}}, "t": {}}
    import tomllib

    assert tomllib.loads(dump_toml(data)) == data


def test_a_2x2_sweep_runs_every_point_once(toy_case, tmp_path, capsys):
    """From a sweep file, two points side by side: 4 points, 4 rows; the toy's damage after
    n steps is d = rate * n (coupler.toy), so the table's d_mean columns are known exactly."""
    toy_case(steps=5, coupling={"plots": False})
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('[sweep]\nbase = "case.toml"\noutputs = ["membrane.d_mean", '
                     '"membrane.d_mean:max", "summary.membrane.d_max", "flow.u_mean_x:min"]\n'
                     '[sweep.vary]\n"membrane.damage_rate" = [0.01, 0.03]\n'
                     '"flow.mobility" = [0.1, 0.2]\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(sweep), "--out", str(out), "--transport", "inprocess",
                 "--jobs", "2"]) == 0
    table = rows(out)
    first, second = (runs(out, r["point"])[0] for r in table[:2])
    assert second["started"] < first["ended"]  # side by side
    assert len(table) == 4
    assert [r["point"] for r in table] == [
        "damage_rate=0.01_mobility=0.1", "damage_rate=0.01_mobility=0.2",
        "damage_rate=0.03_mobility=0.1", "damage_rate=0.03_mobility=0.2"]
    for r in table:
        assert r["status"] == "completed" and r["runs"] == "1" and float(r["wall_s"]) > 0
        d = float(r["membrane.damage_rate"]) * 5
        for col in ("membrane.d_mean", "membrane.d_mean:max", "summary.membrane.d_max"):
            assert float(r[col]) == pytest.approx(d, rel=1e-12), col
        assert runs(out, r["point"])[0]["action"] == "run"
        case = load_case(out / r["point"] / "case.toml")
        assert case.sections["flow"]["mobility"] == float(r["flow.mobility"])
    assert sorted(p.name for p in (out / "plots").iterdir()) == sorted(
        ["membrane.d_mean.png", "membrane.d_mean_max.png", "summary.membrane.d_max.png",
         "flow.u_mean_x_min.png"])
    # the same sweep again without --restart is refused; with it, nothing runs
    with pytest.raises(CaseError, match=r"^--out .*--restart"):
        plan_sweep(tmp_path / "case.toml", {"flow.mobility": [0.1]}, out)
    before = {r["point"]: stamp(out, r["point"]) for r in table}
    assert main(["sweep", str(sweep), "--out", str(out), "--transport", "inprocess",
                 "--restart", "--no-plots"]) == 0
    assert {r["point"]: stamp(out, r["point"]) for r in table} == before
    assert "4 points, 0 to run" in capsys.readouterr().out


def test_a_cut_short_sweep_runs_only_the_missing_points(toy_case, tmp_path, capsys):
    """--max-points 1, then --restart: the first point is not run again; a failing point is
    reported and left (exit 1) until --retry-failed."""
    base = toy_case(steps=4, coupling={"plots": False})
    out = tmp_path / "sw"
    args = ["sweep", str(base), "--set", "membrane.fail_at_step=-1,2", "--set",
            "flow.mobility=0.1,0.2", "--out", str(out), "--transport", "inprocess",
            "--outputs", "membrane.d_mean", "--no-plots"]
    assert main(args + ["--max-points", "1"]) == 1
    first = "fail_at_step=-1_mobility=0.1"
    assert [r["status"] for r in rows(out)] == ["completed", "pending", "pending", "pending"]
    t_first = stamp(out, first)
    assert main(args + ["--restart"]) == 1
    table = {r["point"]: r for r in rows(out)}
    assert [r["status"] for r in table.values()] == ["completed", "completed", "failed", "failed"]
    assert stamp(out, first) == t_first and len(runs(out, first)) == 1
    assert "fails on purpose at step 2" in runs(out, "fail_at_step=2_mobility=0.1")[0]["error"]
    capsys.readouterr()
    assert main(args + ["--restart"]) == 1
    text = capsys.readouterr().out
    assert "0 to run" in text and text.count("failed earlier, left") == 2
    assert main(args + ["--restart", "--retry-failed"]) == 1
    assert [len(runs(out, p)) for p in table] == [1, 1, 2, 2]


def test_bad_keys_are_refused_before_anything_is_written(toy_case, tmp_path):
    base = toy_case(steps=4)
    out = tmp_path / "sw"
    cases = [({"membrane.damage_rat": [0.1]}, r"^membrane\.damage_rat: unknown key"),
             ({"membrane.damage_rate": [0.1, "abc"]},
              r"^membrane\.damage_rate: expected a number.*sweep point damage_rate=abc"),
             ({"flow.mobility": [0.1], "coupling.steps": [3, 0]},
              r"^coupling\.steps: must be >= 1"),
             ({"pipe.length": [1.0]}, r"^pipe: unknown table"),
             ({"coupling.steps.x": [1]}, r"^coupling\.steps\.x: coupling\.steps is a value"),
             ({"flow.mobility": []}, r"^flow\.mobility: give a non-empty list")]
    for vary, match in cases:
        with pytest.raises(CaseError, match=match):
            plan_sweep(base, vary, out)
    # a value only the participant's adapter refuses (the real flow solver's table)
    with pytest.raises(CaseError, match=r"^flow\.tau: must be >= 0\.505, got 0\.4 \(sweep point "
                                        r"tau=0\.4\)"):
        plan_sweep(ROOT / "cases" / "duct.toml", {"flow.tau": [0.9, 0.4]}, out)
    assert main(["sweep", str(base), "--set", "flow.nope=1,2", "--out", str(out)]) == 2
    assert main(["sweep", str(base), "--set", "flow.mobility=1", "--outputs", "x:top",
                 "--out", str(out)]) == 2
    assert not out.exists()
    # a point whose run was made with another case is refused, naming the key
    assert main(["sweep", str(base), "--set", "flow.mobility=0.1", "--out", str(out),
                 "--transport", "inprocess", "--no-plots"]) == 0
    toy_case(steps=4, membrane={"stiffness": 0.3})
    with pytest.raises(CaseError, match=r"^membrane\.stiffness: point mobility=0\.1 was run"):
        plan_sweep(base, {"flow.mobility": [0.1]}, out, restart=True)


def test_keys_varied_together_form_one_axis(toy_case, tmp_path):
    """[sweep.together]: two keys read point by point (2 values) times a third (2 values) are
    4 points, each with the pair as written; unequal lengths and a key both there and in vary
    are refused before anything is written."""
    toy_case(steps=3, coupling={"plots": False})
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('[sweep]\nbase = "case.toml"\noutputs = ["membrane.d_mean"]\n'
                     '[sweep.together]\n"membrane.damage_rate" = [0.01, 0.03]\n'
                     '"flow.mobility" = [0.2, 0.1]\n'
                     '[sweep.vary]\n"membrane.stiffness" = [0.3, 0.5]\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(sweep), "--out", str(out), "--transport", "inprocess",
                 "--no-plots"]) == 0
    table = rows(out)
    assert [r["point"] for r in table] == [
        "damage_rate=0.01_mobility=0.2_stiffness=0.3", "damage_rate=0.01_mobility=0.2_stiffness=0.5",
        "damage_rate=0.03_mobility=0.1_stiffness=0.3", "damage_rate=0.03_mobility=0.1_stiffness=0.5"]
    for r in table:
        case = load_case(out / r["point"] / "case.toml")
        rate, mob = case.sections["membrane"]["damage_rate"], case.sections["flow"]["mobility"]
        assert (rate, mob) in ((0.01, 0.2), (0.03, 0.1))
        assert float(r["membrane.d_mean"]) == pytest.approx(rate * 3, rel=1e-12)
    base = tmp_path / "case.toml"
    with pytest.raises(CaseError, match=r"^flow\.mobility: sweep\.together lists must have one "
                                        r"length: 1 values, membrane\.damage_rate has 2"):
        plan_sweep(base, {}, tmp_path / "x", together={"membrane.damage_rate": [0.1, 0.2],
                                                       "flow.mobility": [0.1]})
    with pytest.raises(CaseError, match=r"^flow\.mobility: varied both on its own"):
        plan_sweep(base, {"flow.mobility": [0.1]}, tmp_path / "x",
                   together={"flow.mobility": [0.2]})
    assert main(["sweep", str(base), "--together", "flow.mobility=0.1,0.2", "--together",
                 "membrane.damage_rate=0.1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_sigterm_stops_the_sweep_and_restart_continues_bitwise(toy_case, tmp_path):
    """SIGTERM while the second point runs: the sweep stops it at a checkpointed step and
    exits 143; --restart skips the first point and continues the second from its checkpoint
    to a run.h5 and membrane output equal to a straight run's."""
    base = toy_case(steps=24, coupling={"plots": False, "checkpoint_every": 4},
                    membrane={"sleep_s": 0.05})
    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "coupler", "sweep", str(base), "--set", "flow.mobility=0.1,0.2",
           "--out", str(out), "--transport", "inprocess", "--jobs", "1", "--no-plots",
           "--outputs", "membrane.d_mean,transport.c_inside:max"]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    second = out / "mobility=0.2" / "run" / "checkpoints" / "checkpoints.json"
    t0 = time.monotonic()
    while not second.exists() and time.monotonic() - t0 < 60 and proc.poll() is None:
        time.sleep(0.02)
    assert second.exists(), proc.communicate()[0]
    proc.send_signal(signal.SIGTERM)
    log = proc.communicate(timeout=60)[0]
    assert proc.returncode == 128 + signal.SIGTERM, log
    summary = json.loads((out / "mobility=0.2" / "run" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["checkpoint_step"] < 24
    assert [r["status"] for r in rows(out)] == ["completed", "interrupted"]
    t_first = stamp(out, "mobility=0.1")
    proc = subprocess.run(cmd + ["--restart"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert stamp(out, "mobility=0.1") == t_first and len(runs(out, "mobility=0.1")) == 1
    assert [r["action"] for r in runs(out, "mobility=0.2")] == ["run", "restart"]
    restarted = json.loads((out / "mobility=0.2" / "run" / "summary.json").read_text())
    assert restarted["restarted_from"] == summary["checkpoint_step"]
    straight = tmp_path / "straight"
    run_case(load_case(out / "mobility=0.2" / "case.toml"), straight, transport="inprocess",
             progress=False)
    a, b = read_diagnostics(straight / "run.h5"), read_diagnostics(out / "mobility=0.2" / "run"
                                                                   / "run.h5")
    assert a.keys() == b.keys() and len(a["step"]) == 24
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ta, tb = h5_datasets(straight), h5_datasets(out / "mobility=0.2" / "run")
    assert ta.keys() == tb.keys()
    for k in ta:
        np.testing.assert_array_equal(ta[k], tb[k], err_msg=k)
    table = rows(out)
    assert [r["status"] for r in table] == ["completed", "completed"]
    assert float(table[1]["membrane.d_mean"]) == a["membrane.d_mean"][-1]


@pytest.mark.mpi
@pytest.mark.timeout(120)
def test_points_side_by_side_share_the_cores_under_mpi(toy_case, tmp_path):
    """Two flow-only points under MPI with --jobs 2: each run is pinned to half the cores, so
    its automatic thread count (the cores it sees) is half of this machine's."""
    from coupler.launch import mpiexec

    try:
        mpiexec()
    except CaseError:  # pragma: no cover - the environment ships the mpich wheel
        pytest.skip("no mpiexec next to sys.executable")
    ncores = len(os.sched_getaffinity(0))
    if ncores < 2:
        pytest.skip("one core: nothing to share")
    base = toy_case(steps=3, roles=("flow",), coupling={"plots": False})
    out = tmp_path / "sw"
    assert main(["sweep", str(base), "--set", "flow.mobility=0.1,0.2", "--out", str(out),
                 "--transport", "mpi", "--jobs", "2", "--no-plots"]) == 0
    for name in ("mobility=0.1", "mobility=0.2"):
        summary = json.loads((out / name / "run" / "summary.json").read_text())
        assert summary["transport"] == "mpi" and summary["status"] == "completed"
        assert summary["threads"] == {"flow": ncores // 2}
