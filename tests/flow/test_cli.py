"""``python -m flow_lbm``: a run writes what it promises; bad input gives one error line, a
non-zero exit, and leaves earlier results untouched (each case through a subprocess)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.output import read_diagnostics, read_lattice

ROOT = Path(__file__).resolve().parents[2]

SMALL = """
[flow]
collision = "trt"

[scene]
type = "duct"
resolution = 8
re = 5.0
length = 2

[run]
steps = {steps}
check_every = 100
steady_tol = {tol}
output_every = 200
checkpoint_every = 200
"""


def run_cli(*args, cwd=ROOT, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "flow_lbm", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def write_case(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_writes_outputs(tmp_path):
    case = write_case(tmp_path, SMALL.format(steps=3000, tol=1e-6))
    out = tmp_path / "run"
    r = run_cli(case, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    for name in ("flow.h5", "flow.xdmf", "summary.json", "case.resolved.json",
                 "checkpoints/checkpoints.json"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    for key in ("steps", "wall_time_s", "mlups", "flow_rate", "final_residual"):
        assert key in s
    assert s["steady"] and s["steps"] < 3000 and s["final_residual"] < 1e-6
    # the duct converges to the series solution: the quadrature of the profile within 1 %
    assert abs(s["flow_rate"] / s["flow_rate_expected_quadrature"] - 1) < 0.01
    assert s["profile_l2_error"] < 0.01
    d = read_diagnostics(out / "flow.h5")
    assert set(d) >= {"step", "time", "max_velocity", "mass", "residual"}
    assert np.all(np.diff(d["step"]) == 100)
    assert np.abs(d["mass"] - d["mass"][0]).max() < 1e-9 * d["mass"][0]  # closed periodic duct
    u = read_lattice(out / "flow.h5", name="velocity")
    assert u.shape == (3, 2, 8, 8)
    resolved = json.loads((out / "case.resolved.json").read_text())
    assert resolved["lattice"]["tau"] == pytest.approx(s["tau"])
    xdmf = (out / "flow.xdmf").read_text()
    assert "velocity" in xdmf and "3DCoRectMesh" in xdmf


BAD = {
    "unknown key": ("[scene]\ncolour = 1\n", "scene.colour: unknown key"),
    "missing key": ("", "run: missing required key"),
    "tau at 1/2": ("[flow]\ntau = 0.5\n", "flow.tau: must be > 0.5"),
    "negative resolution": ("[scene]\nresolution = -4\n", "scene.resolution: must be a positive"),
    "Mach too high": ("[flow]\ntau = 3.0\n", "scene.re: Mach number"),
}


def _bad_case(extra):
    base = {"flow": 'collision = "trt"', "scene": 'type = "duct"\nresolution = 8\nre = 5.0',
            "run": "steps = 10"}
    lines = []
    sections = {}
    cur = None
    for line in extra.splitlines():
        if line.startswith("["):
            cur = line.strip("[]")
            sections.setdefault(cur, [])
        elif line:
            sections[cur].append(line)
    for name, body in base.items():
        if extra == "" and name == "run":
            continue  # the "missing key" case drops [run]
        body_lines = body.splitlines()
        for add in sections.get(name, []):
            k = add.split("=")[0].strip()
            body_lines = [b for b in body_lines if b.split("=")[0].strip() != k] + [add]
        lines += [f"[{name}]", *body_lines, ""]
    return "\n".join(lines)


@pytest.mark.parametrize("what", list(BAD))
def test_bad_case_one_error_line_nothing_overwritten(tmp_path, what):
    extra, expect = BAD[what]
    out = tmp_path / "run"
    out.mkdir()
    marker = out / "summary.json"
    marker.write_text("earlier run\n")
    case = write_case(tmp_path, _bad_case(extra))
    r = run_cli(case, "--out", out, "--force", "--quiet")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ") and expect in lines[0], lines[0]
    assert marker.read_text() == "earlier run\n"  # --force did not act before validation
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_earlier_run_refused_without_force(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("earlier run\n")
    case = write_case(tmp_path, SMALL.format(steps=10, tol=0.0))
    r = run_cli(case, "--out", out, "--quiet")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "earlier run" in lines[0] and "--force" in lines[0]
    assert (out / "summary.json").read_text() == "earlier run\n"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    r = run_cli(case, "--out", out, "--quiet", "--force")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["steps"] == 10


def test_missing_case_file_and_restart_without_checkpoint(tmp_path):
    r = run_cli(tmp_path / "nope.toml", "--out", tmp_path / "run")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not found" in r.stderr
    case = write_case(tmp_path, SMALL.format(steps=10, tol=0.0))
    r = run_cli(case, "--out", tmp_path / "run", "--restart")
    assert r.returncode == 2 and "no checkpoint" in r.stderr
    assert not (tmp_path / "run").exists()


def test_shipped_cases_validate():
    from flow_lbm.config import load_flow_case

    for p in sorted((ROOT / "cases").glob("duct*.toml")) + sorted((ROOT / "cases").glob("crossslot*.toml")):
        load_flow_case(p)
