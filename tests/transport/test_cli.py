"""python -m transport_lbm: case validation, outputs, refusal of an earlier run, restart."""

import json

import h5py
import numpy as np
import pytest

from runtime.output import read_diagnostics, read_lattice
from transport_lbm.__main__ import main

CASE = """
[lattice]
shape = [20, 18, 18]

[transport]
diffusivity = 0.05
diffusivity_inside = 0.02
collision = "hybrid"

[transport.boundaries]
z_lo = {{ kind = "fixed", value = 0.0 }}
z_hi = {{ kind = "zero_flux" }}

[initial]
kind = "inside_outside"
inside = 1.0

[velocity]
kind = "{vkind}"
value = [0.01, 0.0, 0.0]
rate = 0.001

[membrane]
kind = "sphere"
radius = 5.0
refinement = 3
permeability = 0.01
velocity = [{mv}, 0.0, 0.0]

[run]
steps = 40
diagnostics_every = 5
output_every = 20
checkpoint_every = 20
"""


def _write(tmp_path, vkind="shear", mv=0.0, name="case.toml"):
    path = tmp_path / name
    path.write_text(CASE.format(vkind=vkind, mv=mv))
    return path


def test_run_writes_outputs(tmp_path):
    case = _write(tmp_path)
    out = tmp_path / "run"
    assert main([str(case), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 40 and 0 < summary["cbar_inside"] < 1
    d = read_diagnostics(out / "transport.h5")
    assert list(d["step"]) == list(range(0, 41, 5))
    assert np.all(np.diff(d["cbar_inside"]) < 0)
    c = read_lattice(out / "transport.h5", 40, "concentration")
    assert c.shape == (20, 18, 18)
    assert (out / "transport.xdmf").is_file() and (out / "case.resolved.json").is_file()
    assert main([str(case), "--out", str(out), "--quiet"]) == 2  # earlier run, no --force
    assert main([str(case), "--out", str(out), "--quiet", "--force"]) == 0


def test_restart_matches_uninterrupted(tmp_path):
    case = _write(tmp_path, vkind="uniform", mv=0.01)
    full, part = tmp_path / "full", tmp_path / "part"
    assert main([str(case), "--out", str(full), "--quiet"]) == 0
    assert main([str(case), "--out", str(part), "--quiet", "--stop-at", "20"]) == 0
    assert main([str(case), "--out", str(part), "--quiet", "--restart"]) == 0
    a = read_lattice(full / "transport.h5", 40, "concentration")
    b = read_lattice(part / "transport.h5", 40, "concentration")
    np.testing.assert_array_equal(a, b)


def test_bad_case_names_key(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(CASE.format(vkind="spiral", mv=0.0))
    assert main([str(path), "--out", str(tmp_path / "r")]) == 2
    assert "velocity.kind" in capsys.readouterr().err
    path.write_text(CASE.format(vkind="none", mv=0.0).replace("beta", "x").replace(
        'collision = "hybrid"', 'collision = "hybrid"\nbeta = 1.5'))
    assert main([str(path), "--out", str(tmp_path / "r")]) == 2
    assert "transport.beta" in capsys.readouterr().err
    path.write_text(CASE.format(vkind="none", mv=0.0).replace("steps = 40", "steps = 0"))
    assert main([str(path), "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.startswith("error: run.steps: must be >= 1, got 0")
    assert not (tmp_path / "r").exists()


def test_velocity_and_membrane_from_files(tmp_path):
    """A flow output file (velocity field) and a membrane output file (mesh frames)."""
    from runtime.output import RunWriter
    from transport_lbm.meshes import octasphere

    u = np.zeros((3, 20, 18, 18))
    u[0] = 0.01
    with RunWriter(tmp_path, "flow") as w:
        w.write_lattice(0, 0.0, {"velocity": u})
    p, t = octasphere(3, 5.0, (9.5, 8.5, 8.5))
    with RunWriter(tmp_path, "membrane") as w:
        for k in range(5):
            w.write_mesh(k, float(k), p + [0.1 * k, 0, 0], t,
                         cell_data={"permeability": np.full(len(t), 0.02)})
    text = CASE.format(vkind="file", mv=0.0)
    text = text.replace('kind = "file"', f'kind = "file"\nfile = "{tmp_path / "flow.h5"}"')
    text = text.replace('kind = "sphere"', f'kind = "file"\nfile = "{tmp_path / "membrane.h5"}"\n'
                        'file_every = 10')
    text = text.replace("permeability = 0.01", "permeability = -1.0")
    case = tmp_path / "files.toml"
    case.write_text(text)
    out = tmp_path / "run"
    assert main([str(case), "--out", str(out), "--quiet"]) == 0
    with h5py.File(out / "transport.h5") as f:
        pts = f["mesh"][sorted(k for k in f["mesh"] if k.isdigit())[-1]]["points"][...]
    np.testing.assert_allclose(pts, p + [0.4, 0, 0])


def test_warns_when_hybrid_unstable(tmp_path, capsys):
    text = CASE.format(vkind="uniform", mv=0.0).replace("value = [0.01, 0.0, 0.0]",
                                                        "value = [0.2, 0.0, 0.0]")
    text = text.replace("diffusivity_inside = 0.02", "diffusivity_inside = 0.001")
    text = text.replace("steps = 40", "steps = 2")
    path = tmp_path / "unstable.toml"
    path.write_text(text)
    assert main([str(path), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert "linearly unstable" in capsys.readouterr().err
