"""docs/validation/error_vs_time.py: errors, observed order, cost and presets on records whose
answers are known."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def evt():
    spec = importlib.util.spec_from_file_location(
        "error_vs_time", ROOT / "docs" / "validation" / "error_vs_time.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rec(t, dxz, **scalars):
    base = {"dbar_max": 0.1, "dmax": 0.2, "cbar_exit": 0.05, "exit_time": 3.0}
    base.update(scalars)
    return {"series": {"t": np.asarray(t), "D_xz": np.asarray(dxz)}, **base}


def test_errors_against_the_reference(evt):
    """The D_XZ error is the largest deviation on the reference's times inside [0, t_exit]
    relative to the reference's peak; the scalars are relative differences."""
    t = np.linspace(-0.5, 4.0, 451)
    ref = _rec(t, 0.5 * np.sin(t.clip(0.0)) ** 2)
    # a bump of height 0.05 at t = 1 (inside the window), a larger one at t = 3.5 (after exit)
    run_t = np.linspace(-0.5, 4.0, 226)
    bump = 0.05 * np.exp(-((run_t - 1.0) / 0.1) ** 2) + 0.3 * np.exp(-((run_t - 3.5) / 0.1) ** 2)
    run = _rec(run_t, 0.5 * np.sin(run_t.clip(0.0)) ** 2 + bump, dbar_max=0.11, dmax=0.1,
               cbar_exit=None)
    e = evt.errors(run, ref)
    peak = np.max(ref["series"]["D_xz"][(t >= 0) & (t <= 3.0)])
    assert e["dxz"] == pytest.approx(0.05 / peak, rel=2e-3)
    assert e["dbar_max"] == pytest.approx(0.1)
    assert e["dmax"] == pytest.approx(0.5)
    assert e["cbar_exit"] is None


def _row(label, n, cost, err, group="nodes_across", reference=False):
    return {"label": label, "group": group, "value": label, "nodes_across": n,
            "cost_s": cost, "reference": reference, "dxz": err}


def test_observed_order_and_presets(evt):
    """e = 3 N^-2 gives order 2; presets are the cheapest rows within each tolerance, the
    reference when none is, and rows without a cost are never chosen."""
    rows = [_row("ref", 80, 1000.0, 0.0, reference=True)]
    rows += [_row(str(n), n, 10.0 * n, 3.0 * n ** -2.0) for n in (16, 24, 32)]
    assert evt.observed_order(rows, "dxz") == pytest.approx(2.0, abs=1e-12)
    rows.append(_row("cheap-but-unknown-cost", 32, None, 1e-6, group="flow.precision"))
    rows.append(_row("f32", 32, 200.0, 0.004, group="flow.precision"))
    p = evt.presets(rows, "dxz")
    # 3/32^2 = 2.9e-3 at cost 320; the float32 row (0.004 at 200) is cheaper within 1 %
    assert p["preset_1pct"]["label"] == "f32"
    # 3/16^2 = 1.2e-2: outside 1 %, inside 5 % and 10 %, and the cheapest (160)
    assert p["preset_5pct"]["label"] == "16"
    assert p["preset_10pct"]["label"] == "16"
    tight = [r for r in rows if r["label"] in ("ref", "16")]
    assert evt.presets(tight, "dxz")["preset_1pct"]["label"] == "ref"


def test_cost_of_a_restarted_run_and_a_cached_spinup(evt, tmp_path):
    """The per-step time counts only the steps run since the restart; a run that started from
    the spun-up flow cache is charged the spin-up of the run that saved it."""
    run = tmp_path / "point" / "run"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({
        "steps": 1000, "restarted_from": 600,
        "timings_s": {"flow": {"total": 50.0, "initialize": 10.0}}}))
    (run.parent / "log.txt").write_text(
        "flow: started from the cached spun-up flow /cache/abc\n")
    c = evt.cost(run, {"/cache/abc": 123.0})
    assert c["step_s"] == pytest.approx(40.0 / 400)
    assert c["cost_s"] == pytest.approx(123.0 + 1000 * 0.1)
    assert evt.cost(run, {})["cost_s"] is None
    assert evt.cost(run, {}, spinup_s=7.0)["cost_s"] == pytest.approx(107.0)


def test_failed_step_is_read_from_the_instability_message(evt):
    msg = ("participant 'membrane' failed: InstabilityError: numerical instability: membrane "
           "force at step 1712, node 738 at (79.57, 6.7, 93.39) (in membrane.forces at step 1712)")
    assert evt._failed_step(msg) == 1712
    assert evt._failed_step("participant 'flow' failed: MemoryError") is None


@pytest.mark.parametrize("name, point", [
    ("error_vs_time.json", "re40_n80"),
    ("error_vs_time_re0.4.json", "re0.4_ca/nodes_across=40_ca=0.2_membrane.output_every=100_"
                                 "transport.output_every=1800_checkpoint_every=2000")])
def test_the_recorded_reference_and_the_kept_rows_reproduce_the_shipped_table(evt, tmp_path, name,
                                                                              point):
    """``--ref-recorded POINT --keep-recorded`` with no new run rebuilds the shipped result
    from the study's recorded tables: the same rows and presets (the run folders are gone);
    for Re 40 and for Re 0.4."""
    shipped = ROOT / "bench" / "results" / name
    out = tmp_path / "evt.json"
    out.write_text(shipped.read_text())
    old = json.loads(shipped.read_text())
    new = evt.main(["--ref-recorded", point, "--keep-recorded", "--order-min-nodes",
                    str(old["order_min_nodes"]), "--out-json", str(out),
                    "--out-csv", str(tmp_path / "evt.csv"), "--out-png", str(tmp_path / "e.png")])
    strip = [{k: v for k, v in r.items() if k != "cpu_model"} for r in new["runs"]]
    assert strip == [{k: v for k, v in r.items() if k != "cpu_model"} for r in old["runs"]]
    for k, o in old["outputs"].items():
        for level in ("preset_1pct", "preset_5pct", "preset_10pct"):
            assert new["outputs"][k][level] == o[level]


def test_kept_rows_of_another_reference_are_refused(evt, tmp_path):
    """Rows computed against one reference are not mixed with errors against another."""
    ref = evt.recorded_reference("re40_n80")
    other = dict(ref, dbar_max=ref["dbar_max"] * 1.01)
    with pytest.raises(SystemExit, match="another reference.*dbar_max"):
        evt.kept_rows(ROOT / "bench" / "results" / "error_vs_time.json", other, set())
    with pytest.raises(SystemExit, match="no such point"):
        evt.recorded_reference("no_such_point")


def test_observed_order_with_the_references_own_error(evt):
    """Errors against a finite reference, e = C (N^-p - N_ref^-p), give back p; the slope that
    treats the reference as exact overstates it; a range bound gives None."""
    rows = [_row("ref", 80, 1000.0, 0.0, reference=True)]
    rows += [_row(str(n), n, 10.0 * n, 3.0 * (n ** -2.0 - 80.0 ** -2.0)) for n in (40, 48, 60)]
    assert evt.observed_order_finite_ref(rows, "dxz", 80) == pytest.approx(2.0, abs=2e-3)
    assert evt.observed_order_finite_ref(rows, "dxz", 80, min_nodes=48) == pytest.approx(2.0, abs=2e-3)
    assert evt.observed_order(rows, "dxz", 48) > 3.0
    flat = [_row("ref", 80, 1000.0, 0.0, reference=True), _row("40", 40, 1.0, 0.1),
            _row("60", 60, 1.0, 0.1)]  # no decrease: the fit runs to the lower bound
    assert evt.observed_order_finite_ref(flat, "dxz", 80) is None


def test_re04_errors_fall_with_resolution():
    """The shipped Re 0.4 table: every output's error falls from 16 to 24 to 32 across, and the
    order fitted against the finite 40-across reference is at least 2 (measured 2.0-3.0)."""
    res = json.loads((ROOT / "bench" / "results" / "error_vs_time_re0.4.json").read_text())
    rows = {r["nodes_across"]: r for r in res["runs"] if r["group"] == "nodes_across"
            and not r["reference"]}
    assert sorted(rows) == [16, 24, 32] and res["reference_nodes_across"] == 40
    for k in ("dxz", "dbar_max", "dmax", "cbar_exit"):
        assert rows[16][k] > rows[24][k] > rows[32][k] > 0, k
        assert res["outputs"][k]["observed_order_finite_ref"] >= 2.0, k
