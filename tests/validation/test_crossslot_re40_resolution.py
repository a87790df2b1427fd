"""The shipped Re 40 case at 40 and at 80 nodes across (the study's resolution): D_XZ(t U/l)
agrees over t U/l in [0, 2] within ``DXZ_TOLERANCE`` (slow: about an hour and a half on two
cores; figures in docs/validation/crossslot_re40.md and ``crossslot_dxz_40_vs_80`` of
docs/validation/paper_scene.json)."""

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.launch import run_case
from runtime.caseio import load_toml

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "cases" / "paper" / "re40.toml"
DXZ_TOLERANCE = 0.05
"""Largest |D_XZ(40 across) - D_XZ(80 across)| over t U/l in [0, 2], about 10 % of the D_XZ
reached at t U/l = 1.2 (0.55): measured 0.026 (docs/validation/crossslot_re40.md; the damage
differs far more, which this test does not bound)."""


def _record_module():
    spec = importlib.util.spec_from_file_location(
        "crossslot_re40", ROOT / "docs" / "validation" / "crossslot_re40.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(tmp_path, nodes_across):
    data = load_toml(CASE)
    data["case"]["nodes_across"] = nodes_across
    data["coupling"]["checkpoint_every"] = 0
    data["coupling"]["plots"] = False
    for role in ("flow", "transport"):
        data[role]["output_every"] = 0
    out = tmp_path / f"n{nodes_across}"
    run_case(case_from_dict(data, str(CASE)), out, transport="mpi", progress=False)
    return out


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.timeout(3 * 3600)
def test_dxz_agrees_between_40_and_80_across(tmp_path):
    rec = _record_module()
    csvs = []
    for n in (40, 80):
        r = rec.record(_run(tmp_path, n))
        cols = r.pop("columns")
        path = tmp_path / f"n{n}.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(cols))
            for row in zip(*(np.asarray(v) for v in cols.values())):
                w.writerow([f"{x:.6g}" for x in row])
        assert r["status"] == "completed" and r["t_end"] > 1.9
        csvs.append(path)
    assert rec.compare(*csvs) <= DXZ_TOLERANCE
