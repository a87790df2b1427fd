"""docs/paper/study.py on a synthetic run folder whose answers are known.

A rigid sphere of radius a = 2 moves along +x through the inlet arm to the centre of a
cross-slot square of half-width l = 5, then along +z out of the square, at one lattice unit per
step; its diagnostics (D_XZ, damage, solute) are prescribed functions of time. The reader must
find t = 0 (the first node at x = -l), the exit (no node left in the square) and the values at
those times to within one frame.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from membrane_fem.mesh import octahedron_sphere
from runtime.output import RunWriter, prepare_run_dir

ROOT = Path(__file__).resolve().parents[2]
L, A, CENTRE = 5.0, 2.0, (20.0, 2.0, 20.0)
SPT = 10.0  # steps per unit of t U / l


def _study():
    spec = importlib.util.spec_from_file_location("study", ROOT / "docs" / "paper" / "study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _path(step):
    """Centre of the sphere at ``step``: from x = 5 along +x to the centre (step 15), then +z."""
    if step <= 15:
        return np.array([5.0 + step, CENTRE[1], CENTRE[2]])
    return np.array([CENTRE[0], CENTRE[1], CENTRE[2] + (step - 15)])


def _write_run(run):
    prepare_run_dir(run, force=True)
    x0, tri = octahedron_sphere(3)
    x0 = A * x0
    lattice = {"l": L, "shape": [41, 5, 41], "x_minus_l": CENTRE[0] - L, "steps_per_t": SPT,
               "t0_step": 8.0, "radius": A, "membrane_nodes": len(x0), "triangles": len(tri),
               "nodes_across": 10}
    groups = {"re": 40.0, "ca": 0.2, "eta": 0.0, "lambda_mu": 5.0, "pe": 20.0, "damage": True}
    (run / "case.resolved.json").write_text(json.dumps({"extra": {"case": {
        "groups": groups, "lattice": lattice}}}))
    mem = RunWriter(run, "membrane")
    diag = RunWriter(run, "run")
    for step in range(0, 41):
        x = x0 + _path(step)
        mem.write_mesh(step, float(step), x, tri)
        diag.diagnostics(step, float(step), **{
            "membrane.D_xz": 0.01 * step, "membrane.height": 1.0 + 0.001 * step,
            "membrane.d_mean": 0.002 * step, "membrane.d_max": min(1.0, 0.05 * step),
            "membrane.n_full_damage": 3.0 if step >= 20 else 0.0,
            "membrane.cx": _path(step)[0], "membrane.cy": _path(step)[1],
            "membrane.cz": _path(step)[2],
            "transport.c_inside": 0.001 * step})
    mem.close()
    diag.close()
    (run / "summary.json").write_text(json.dumps({"status": "completed", "wall_s": 1.5}))


def test_time_origin_exit_and_values(tmp_path):
    study = _study()
    run = tmp_path / "re40_ca" / "p" / "run"
    run.parent.mkdir(parents=True)
    _write_run(run)
    rec = study.read_run(run)
    # leading node x = 5 + step + 2 reaches x = -l = 15 at step 8
    assert rec["t0_step"] == pytest.approx(8.0, abs=1e-9)
    # the last node leaves z < 25 when 20 + (step - 15) - 2 >= 25: step 22 -> between frames 22 and 23
    # (frame 22: the lowest node at z = 25.0 exactly is not inside |z - 20| < 5)
    exit_step = rec["exit_time"] * SPT + 8.0
    assert 21.0 <= exit_step <= 23.0
    assert rec["dxz_max"] == pytest.approx(0.01 * (rec["exit_time"] * SPT + 8.0), abs=0.011)
    assert rec["cbar_exit"] == pytest.approx(0.001 * exit_step, rel=1e-9)
    assert rec["dmax"] == 1.0 and rec["dbar_max"] == pytest.approx(0.08)
    assert rec["lysis_fraction"] == pytest.approx(3.0 / 512)
    assert rec["t_end"] == pytest.approx((40 - 8) / SPT)
    # along x onto the outlet axis, then along it: no turn about it
    assert rec["turn_deg"] == pytest.approx(0.0, abs=1e-9)
    # the tables and a figure from the sweep folder
    study.HERE = tmp_path / "out"
    study.HERE.mkdir()
    study.main([str(tmp_path)])
    rows = (study.HERE / "results.csv").read_text().splitlines()
    assert rows[0].split(",") == list(study.COLUMNS)
    assert len(rows) == 2 and rows[1].startswith("8,40,0.2,0,5,20,10,True,")
    assert (study.HERE / "fig8.png").stat().st_size > 1000


def test_rows_of_gone_run_folders_are_kept(tmp_path):
    """A second pass without the run folder keeps its row, its series and its figure."""
    study = _study()
    run = tmp_path / "runs" / "re40_ca" / "p" / "run"
    run.parent.mkdir(parents=True)
    _write_run(run)
    study.HERE = tmp_path / "out"
    study.HERE.mkdir()
    study.main([str(tmp_path / "runs")])
    first = (study.HERE / "results.csv").read_text()
    (study.HERE / "fig8.png").unlink()
    empty = tmp_path / "empty"
    empty.mkdir()
    study.main([str(empty)])
    assert (study.HERE / "results.csv").read_text() == first
    assert (study.HERE / "fig8.png").stat().st_size > 1000
    rec, = study.read_recorded(study.HERE)
    assert rec["nodes_across"] == 10 and rec["damage"] is True and rec["figure"] == "8"
    assert rec["series"]["t"][0] == pytest.approx(-0.8)
    with pytest.raises(SystemExit, match="no finished runs"):
        study.main([str(empty), "--no-recorded"])


def test_turn_about_the_outlet_axis():
    """One and a half turns on a circle of radius 0.3 l are 540 degrees, either way round; a
    path through the axis does not count the angle jump at it."""
    study = _study()
    phi = np.linspace(0.0, 3.0 * np.pi, 301)
    assert study.turn_angle(0.3 * np.cos(phi), 0.3 * np.sin(phi)) == pytest.approx(540.0)
    assert study.turn_angle(0.3 * np.cos(phi), -0.3 * np.sin(phi)) == pytest.approx(540.0)
    x = np.linspace(-1.0, 1.0, 41)
    assert study.turn_angle(x, np.zeros_like(x)) == 0.0
    cum = study.turn_series(0.3 * np.cos(phi), 0.3 * np.sin(phi))
    assert cum[150] == pytest.approx(270.0) and np.all(np.diff(cum) > 0)


@pytest.mark.parametrize("sweep, re, ca, fig", [("re40_ca", 40.0, 0.2, "8"),
                                               ("re0.4_ca", 0.4, 0.1, "13"),
                                               ("re40_eta", 40.0, 0.2, "14"),
                                               ("re80_eta", 80.0, 0.2, "15"),
                                               ("design_map_viscous", 4.0, 0.1, "map"),
                                               ("re40_eta_n80", 40.0, 0.2, "14"),
                                               ("re80_eta_n80", 80.0, 0.2, "15"),
                                               ("re0.4_nodamage", 0.4, 0.2, "8"),
                                               ("re40_nodamage_n80", 40.0, 0.2, "8"),
                                               ("design_map_n80", 80.0, 0.1, "map")])
def test_figure_of_sweep(sweep, re, ca, fig):
    assert _study().figure_of(sweep, {"re": re, "ca": ca}) == fig


def test_readme_tables_are_replaced_between_their_markers(tmp_path):
    """Only the named block changes; a block without a table and the text around it stay."""
    study = _study()
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- study.py: eta -->\nold\n<!-- /study.py -->\nmiddle\n"
                      "<!-- study.py: other -->\nkeep\n<!-- /study.py -->\nend\n")
    rec = {"re": 40.0, "ca": 0.2, "eta": 10.0, "lambda_mu": 5.0, "pe": 20.0,
           "nodes_across": 40, "dxz_max": 0.35161, "height_max": 1.2561, "dbar_max": 0.016410,
           "dmax": 0.0591, "lysis_fraction": 0.0, "exit_time": None, "cbar_exit": None,
           "turn_deg": 1e-11, "wall_s": 552.5}
    table = study.markdown_table([rec])
    assert study.update_readme(readme, {"eta": table, "absent": "x"}) == ["eta"]
    text = readme.read_text()
    assert text.startswith("intro\n<!-- study.py: eta -->\n| Re | Ca | eta |")
    assert "| 40 | 0.2 | 10 | 5 | 20 | 40 | 0.352 | 1.256 | 0.0164 | 0.0591 | 0 |  |  | 0 | 552 |" in text
    assert "old" not in text and "\nmiddle\n<!-- study.py: other -->\nkeep\n" in text
    assert text.endswith("<!-- /study.py -->\nend\n")
