"""Run folders, HDF5/XDMF output, checkpoints."""

import json
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from runtime.checkpoint import load_checkpoint, save_checkpoint
from runtime.errors import CaseError, RunDirError
from runtime.output import (RunWriter, check_output, prepare_run_dir, read_diagnostics, read_lattice,
                            write_summary)


def test_run_dir_refuses_earlier_run_and_keeps_it(tmp_path):
    out = prepare_run_dir(tmp_path / "run")
    (out / "summary.json").write_text("{\"old\": 1}")
    with pytest.raises(RunDirError, match="--force"):
        prepare_run_dir(out)
    assert json.loads((out / "summary.json").read_text()) == {"old": 1}
    prepare_run_dir(out, force=True)
    assert not any(out.iterdir())


def test_lattice_and_mesh_roundtrip_and_xdmf(tmp_path, rng):
    u = rng.standard_normal((3, 5, 4, 3))
    rho = rng.standard_normal((5, 4, 3))
    pts = rng.standard_normal((6, 3))
    tri = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]])
    with RunWriter(tmp_path, "flow") as w:
        for step in (0, 10):
            w.write_lattice(step, step * 0.5, {"velocity": u * (step + 1), "density": rho})
            w.write_mesh(step, step * 0.5, pts + step, tri,
                         point_data={"force": pts, "damage": np.ones(6)}, cell_data={"damage": np.arange(3.0)})
            w.diagnostics(step, step * 0.5, umax=float(step), mass=1.0)
    assert np.array_equal(read_lattice(tmp_path / "flow.h5", 10, "velocity"), 11 * u)
    assert np.array_equal(read_lattice(tmp_path / "flow.h5", 0, "density"), rho)
    diag = read_diagnostics(tmp_path / "flow.h5")
    assert list(diag["step"]) == [0, 10] and list(diag["umax"]) == [0.0, 10.0]
    root = ET.parse(tmp_path / "flow.xdmf").getroot()
    grids = root.findall("./Domain/Grid")
    assert [g.get("Name") for g in grids] == ["lattice", "membrane"]
    assert len(grids[0].findall("Grid")) == 2
    topo = grids[0].find("Grid/Topology")
    assert topo.get("Dimensions") == "3 4 5"  # z y x: ParaView's order
    with h5py.File(tmp_path / "flow.h5") as f:
        for item in root.iter("DataItem"):
            if item.get("Format") == "HDF":
                path = item.text.split(":", 1)[1]
                dims = tuple(int(d) for d in item.get("Dimensions").split())
                assert f[path].shape == dims, path
    write_summary(tmp_path, {"steps": np.int64(3), "bad": float("nan")})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"steps": 3, "bad": None}


def test_checkpoint_roundtrip_is_exact_and_checked(tmp_path, rng):
    arrays = {"f": rng.standard_normal((19, 4, 4, 4)), "n": np.arange(5)}
    save_checkpoint(tmp_path, "flow", arrays, {"step": 7})
    back, meta = load_checkpoint(tmp_path, "flow")
    assert meta["step"] == 7
    assert all(np.array_equal(back[k], v) and back[k].dtype == v.dtype for k, v in arrays.items())
    with h5py.File(tmp_path / "flow.ckpt.h5", "a") as f:
        f["n"][0] = 99
    with pytest.raises(CaseError, match="does not match"):
        load_checkpoint(tmp_path, "flow")
    with pytest.raises(CaseError, match="no checkpoint"):
        load_checkpoint(tmp_path, "membrane")


def test_check_output_restart_rules(tmp_path):
    out = prepare_run_dir(tmp_path / "run")
    (out / "summary.json").write_text("{}")
    with pytest.raises(RunDirError):
        check_output(out, "flow")
    with pytest.raises(CaseError, match="exclude each other"):
        check_output(out, "flow", force=True, restart=True)
    with pytest.raises(CaseError, match="no checkpoint"):
        check_output(out, "flow", restart=True)
    save_checkpoint(out / "checkpoints", "flow", {"f": np.zeros(2)}, {"step": 1})
    assert check_output(out, "flow", restart=True) == out
    with pytest.raises(CaseError, match="no checkpoint"):
        check_output(out, "transport", restart=True)
