"""The coupled case files of the real solvers: they validate, agree with the case builder, and
the demo runs end to end (shortened) writing its ParaView files and plots."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from runtime.caseio import load_toml
from coupler.config import case_from_dict, load_case
from coupler.contract import check_declarations
from coupler.launch import run_case
from coupler.registry import create

ROOT = Path(__file__).resolve().parents[2]


def _lib():
    path = ROOT / "tests" / "validation" / "test_coupled_capsule_shear.py"
    spec = importlib.util.spec_from_file_location("capsule_shear_lib", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["capsule_shear.toml", "demo.toml"])
def test_case_files_validate(name):
    case = load_case(ROOT / "cases" / name)
    ps = [create(r, case) for r in case.roles]
    check_declarations([p.declare() for p in ps], case.coupling.scheme)


def test_capsule_case_file_matches_the_builder():
    data = load_toml(ROOT / "cases" / "capsule_shear.toml")
    built = _lib().capsule_shear_case(radius=8.0, ca_g=0.15, gamma_t=6.0)
    assert data["coupling"]["steps"] == built["coupling"]["steps"]
    assert data["flow"]["shape"] == built["flow"]["shape"]
    np.testing.assert_allclose(data["flow"]["shear_rate"], built["flow"]["shear_rate"], rtol=1e-12)
    np.testing.assert_allclose(data["membrane"]["G_s"], built["membrane"]["G_s"], rtol=1e-12)
    assert data["membrane"]["mesh"]["center"] == built["membrane"]["mesh"]["center"]
    # Ca_G = mu gamma_dot a / G_s, mu = nu = (tau - 1/2)/3
    nu = (data["flow"]["tau"] - 0.5) / 3
    ca_g = nu * data["flow"]["shear_rate"] * 8.0 / data["membrane"]["G_s"]
    np.testing.assert_allclose(ca_g, 0.15, rtol=1e-12)
    np.testing.assert_allclose(data["flow"]["shear_rate"] * 64 / nu, 0.1, rtol=1e-12)


def test_demo_runs_and_writes_its_outputs(tmp_path):
    data = load_toml(ROOT / "cases" / "demo.toml")
    data["coupling"]["steps"] = 6
    data["flow"]["spinup_steps"] = 20
    for role in ("flow", "membrane", "transport"):
        data[role]["output_every"] = 3
    case = case_from_dict(data)
    summary = run_case(case, tmp_path / "run", transport="inprocess", progress=False)
    out = tmp_path / "run"
    for name in ("flow", "membrane", "transport", "run"):
        assert (out / f"{name}.xdmf").is_file(), name
    for role in ("membrane", "transport"):
        assert (out / "plots" / f"{role}.png").is_file()
    final = summary["final"]
    for key in ("membrane.D_xz", "membrane.d_mean", "transport.c_inside"):
        assert np.isfinite(final[key]), key
    assert json.loads((out / "summary.json").read_text())["steps"] == 6


@pytest.mark.mpi
@pytest.mark.timeout(180)
def test_real_solvers_under_mpi_equal_in_process(tmp_path):
    """MPMD (three processes, shared-memory volume fields) gives the in-process numbers
    bitwise for the real flow, membrane and transport."""
    from runtime.output import read_diagnostics

    lines = ["[coupling]", "steps = 8", "record_every = 0", "plots = false",
             "[flow]", 'scene = "shear"', "shape = [16, 12, 16]", "shear_rate = 2e-3",
             "[membrane]", 'law = "neohookean"', "G_s = 5e-3", "initial_damage = 0.5",
             "[membrane.mesh]", "refinement = 2", "radius = 3.0", "center = [7.5, 5.5, 7.5]",
             "[membrane.damage]", "Y_D = 1e30", "k_p = 0.02",
             "[transport]", "diffusivity = 0.1"]
    path = tmp_path / "case.toml"
    path.write_text("\n".join(lines) + "\n")
    case = load_case(path)
    run_case(case, tmp_path / "ip", transport="inprocess", progress=False)
    run_case(case, tmp_path / "mpi", transport="mpi", progress=False, capture=True,
             timeout_s=150)
    a = read_diagnostics(tmp_path / "ip" / "run.h5")
    b = read_diagnostics(tmp_path / "mpi" / "run.h5")
    assert set(a) == set(b) and "transport.c_inside" in a
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
