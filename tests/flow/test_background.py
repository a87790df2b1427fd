"""Cached steady background flow (flow_lbm.background): a second run loads instead of spinning
up and gives the same fields; a changed flow parameter misses the cache; a file under the
right hash with the wrong key is refused; the key ignores what does not change the flow.

Scene: the cross-slot at 6 nodes across, arms 2 l, Re = 10 (spins up in ~1500 steps)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.output import prepare_run_dir
from flow_lbm import background
from flow_lbm.config import build_flow_case
from flow_lbm.scenes import build_scene, run_scene

TOL = 1e-6


def _case(cache, **scene):
    sc = {"type": "crossslot", "resolution": 6, "re": 10.0, "arm_length": 2.0}
    sc.update(scene)
    return build_flow_case({"scene": sc, "run": {"steps": 30000, "steady_tol": TOL, "check_every": 100,
                                                 "background": "auto", "background_dir": str(cache)}})


def _run(case, out):
    from runtime.output import read_diagnostics

    scene = build_scene(case)
    res = run_scene(scene, prepare_run_dir(out), progress=False)
    m = read_diagnostics(out / "flow.h5")["mass"]
    res.summary["mass_drift_last_check"] = float(m[-1] / m[-2] - 1)
    return res, scene.solver.velocity(), scene.solver.density()


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    res, u, rho = _run(_case(cache), tmp_path_factory.mktemp("run1"))
    return cache, res, u, rho


def test_second_run_loads_and_matches(first, tmp_path, capsys):
    cache, res1, u1, rho1 = first
    assert res1.steady and res1.summary["background"]["status"] == "saved"
    # the held mass (run_scene): the interior exactly, the face nodes settle with the flow
    assert abs(res1.summary["mass_drift_last_check"]) < 1e-7
    assert res1.steps > 500  # it really spun up
    scene = build_scene(_case(cache))
    res2 = run_scene(scene, prepare_run_dir(tmp_path / "run2"), progress=True)
    err = capsys.readouterr().err
    assert "started from the cached steady background flow" in err
    b = res2.summary["background"]
    assert b["status"] == "loaded" and b["hash"] == res1.summary["background"]["hash"]
    assert res2.steady and res2.steps <= 200  # two checks, instead of the spin-up
    u2, rho2 = scene.solver.velocity(), scene.solver.density()
    scale = np.abs(u1).max()
    assert np.abs(u2 - u1).max() < 10 * TOL * scale  # the same steady flow
    assert np.abs(rho2 - rho1).max() < 1e-6
    s = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert s["background"]["status"] == "loaded"


@pytest.mark.parametrize("change", [{"re": 12.0}, {"wall_offset": 0.25}, {"outlet": "pressure"}],
                         ids=["re", "wall_offset", "outlet"])
def test_changed_parameter_misses(first, change, capsys):
    cache, res1, _, _ = first
    case = _case(cache, **change)
    assert background.key_hash(background.flow_key(case)) != res1.summary["background"]["hash"]
    solver = build_scene(case).solver
    before = solver.state_arrays()["populations"]
    r = background.lookup(case, solver)
    assert r["status"] == "missing" and "no cached background flow" in capsys.readouterr().err
    assert np.array_equal(solver.state_arrays()["populations"], before)  # untouched


def test_key_mismatch_is_refused(first, tmp_path, capsys):
    """A cached file under this case's hash whose recorded key differs is refused."""
    cache, _, _, _ = first
    case = _case(tmp_path)
    solver = build_scene(case).solver
    key = background.flow_key(case)
    from runtime.checkpoint import save_checkpoint

    st = solver.state_arrays()
    wrong = dict(key, tau=key["tau"] + 0.01)
    save_checkpoint(tmp_path / background.key_hash(key), "flow",
                    {"populations": st["populations"], "time_step": st["time_step"]},
                    {"step": 1, "key": wrong})
    r = background.lookup(case, solver)
    assert r["status"] == "refused"
    err = capsys.readouterr().err
    assert "refused" in err and "tau" in err


def test_key_ignores_run_and_threads_but_not_flow_parameters(tmp_path):
    base = _case(tmp_path)
    k = background.flow_key(base)
    other_run = build_flow_case({"scene": {"type": "crossslot", "resolution": 6, "re": 10.0,
                                           "arm_length": 2.0},
                                 "flow": {"threads": 1},
                                 "run": {"steps": 5, "steady_tol": 1e-3, "background": "auto"}})
    assert background.flow_key(other_run) == k
    for flow in ({"collision": "bgk"}, {"precision": "float32"}, {"tau": 0.54}, {"magic": 0.25}):
        c = build_flow_case({"scene": {"type": "crossslot", "resolution": 6, "re": 10.0,
                                       "arm_length": 2.0}, "flow": flow, "run": {"steps": 5}})
        assert background.key_hash(background.flow_key(c)) != background.key_hash(k), flow
    for scene in ({"wall_model": "halfway"}, {"arm_length": 3.0}, {"resolution": 8}):
        c = _case(tmp_path, **scene)
        assert background.key_hash(background.flow_key(c)) != background.key_hash(k), scene


def test_default_dir_and_validation(tmp_path):
    from runtime.errors import CaseError

    c = build_flow_case({"scene": {"type": "crossslot", "resolution": 6, "re": 10.0},
                         "run": {"steps": 5}})
    assert c.run.background == "off"
    assert background.cache_dir(c).parts[-2:] == ("build", "flow-cache")
    with pytest.raises(CaseError, match="run.background"):
        build_flow_case({"scene": {"type": "crossslot", "resolution": 6, "re": 10.0},
                         "run": {"steps": 5, "background": "yes"}})
    with pytest.raises(CaseError, match="steady_tol"):
        build_flow_case({"scene": {"type": "crossslot", "resolution": 6, "re": 10.0},
                         "run": {"steps": 5, "background": "auto"}})
