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
    groups = {"re": 40.0, "ca": 0.2, "eta": 0.0, "damage": True}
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
            "membrane.cx": _path(step)[0], "membrane.cz": _path(step)[2],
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
    # the tables and a figure from the sweep folder
    study.HERE = tmp_path / "out"
    study.HERE.mkdir()
    study.main([str(tmp_path)])
    rows = (study.HERE / "results.csv").read_text().splitlines()
    assert rows[0].split(",") == list(study.COLUMNS)
    assert len(rows) == 2 and rows[1].startswith("8,40,0.2,0,10,True,")
    assert (study.HERE / "fig8.png").stat().st_size > 1000
