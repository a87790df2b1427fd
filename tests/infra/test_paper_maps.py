"""docs/paper/maps.py (Figs. 9-12) on a synthetic run folder written with runtime.output.

A rigid sphere of radius a = 2 moves along +x at one lattice unit per step (centre x = 5.5 +
step, l = 5, so its leading node reaches x = -l = 15 at step 7.5: t = 0), with a seeded random
damage per triangle that grows with time and is largest on the triangle at the +x pole; the
solute field is linear in x and z, ``c = 0.001 step (1 + (x - 20)/10 + (z - 20)/40)``, so its
value on the plane through the (half-node) centroid is known exactly. Membrane frames every 2
steps, solute frames every 3.
"""

import json
import runpy
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from membrane_fem.mesh import octahedron_sphere
from runtime.errors import CaseError
from runtime.output import RunWriter, prepare_run_dir

ROOT = Path(__file__).resolve().parents[2]
L, A, SHAPE = 5.0, 2.0, (41, 5, 41)
SPT, T0 = 10.0, 7.5  # steps per unit of t U / l; the step of t = 0


@pytest.fixture(scope="module")
def maps():
    """docs/paper/maps.py's functions (it is a script, not a package module)."""
    return SimpleNamespace(**runpy.run_path(str(ROOT / "docs" / "paper" / "maps.py")))


def _centre(step):
    return np.array([5.5 + step, 2.0, 20.0])


def _damage(base, step):
    return np.minimum(1.0, 0.02 * step * base)


def _conc(step):
    x, _, z = np.meshgrid(*(np.arange(n, dtype=float) for n in SHAPE), indexing="ij")
    return 0.001 * step * (1.0 + (x - 20.0) / 10.0 + (z - 20.0) / 40.0)


def _inside(step):
    g = np.meshgrid(*(np.arange(n, dtype=float) for n in SHAPE), indexing="ij")
    c = _centre(step)
    return ((g[0] - c[0]) ** 2 + (g[1] - c[1]) ** 2 + (g[2] - c[2]) ** 2 < A ** 2).astype(np.uint8)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run = tmp_path_factory.mktemp("maps") / "run"
    prepare_run_dir(run, force=True)
    x0, tri = octahedron_sphere(3)
    x0 = A * x0
    base = np.random.default_rng(12).uniform(0.0, 0.5, len(tri))
    pole = int(np.argmax(x0[tri].mean(axis=1)[:, 0]))
    base[pole] = 1.0
    lattice = {"l": L, "shape": list(SHAPE), "x_minus_l": 20.0 - L, "steps_per_t": SPT,
               "t0_step": 8.0, "radius": A, "membrane_nodes": len(x0), "triangles": len(tri),
               "nodes_across": 10}
    groups = {"re": 40.0, "ca": 0.2, "eta": 0.0, "damage": True}
    (run / "case.resolved.json").write_text(json.dumps({"extra": {"case": {
        "groups": groups, "lattice": lattice}}}))
    mem, diag, tr = RunWriter(run, "membrane"), RunWriter(run, "run"), RunWriter(run, "transport")
    for step in range(0, 31):
        c = _centre(step)
        if step % 2 == 0:
            mem.write_mesh(step, float(step), x0 + c, tri, cell_data={"damage": _damage(base, step)})
        if step % 3 == 0:
            tr.write_lattice(step, float(step), {"concentration": _conc(step),
                                                 "inside": _inside(step)})
        diag.diagnostics(step, float(step), **{
            "membrane.D_xz": 0.0, "membrane.height": 1.0, "membrane.d_mean": 0.01 * step,
            "membrane.d_max": min(1.0, 0.02 * step), "membrane.n_full_damage": 0.0,
            "membrane.cx": c[0], "membrane.cz": c[2], "transport.c_inside": 0.0})
    for w in (mem, diag, tr):
        w.close()
    return {"dir": run, "x0": x0, "tri": tri, "base": base}


def _rows(csv_path):
    import csv

    with open(csv_path) as fh:
        return list(csv.DictReader(fh))


def test_damage_maps_frames_and_numbers(maps, run, tmp_path):
    out = tmp_path / "fig10"
    maps.main([str(run["dir"]), "--out", str(out), "--figure", "10",
               "--times", "0.31,0.62,0.93"])
    assert (out / "fig10.png").stat().st_size > 5000
    rows = _rows(out / "fig10.csv")
    assert [r["panel"] for r in rows] == ["a1", "b1", "a2", "b2", "a3", "b3"]
    # nearest membrane frames (every 2 steps) to steps 7.5 + 10 t = 10.6, 13.7, 16.8
    for k, step in enumerate((10, 14, 16)):
        for r in rows[2 * k: 2 * k + 2]:
            assert int(r["step"]) == step
            assert float(r["t"]) == pytest.approx((step - T0) / SPT, abs=1e-6)
            d = _damage(run["base"], step)
            assert float(r["d_max"]) == pytest.approx(d.max(), rel=1e-5)
            p = run["x0"][run["tri"]]
            area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
            assert float(r["d_mean"]) == pytest.approx((d * area).sum() / area.sum(), rel=1e-5)
            assert float(r["dmax_rx"]) > 0.9 and abs(float(r["dmax_ry"])) < 0.2
            # the volume centroid of the sphere (octahedral mesh: exact by symmetry)
            c = (_centre(step) - np.array([20.0, 2.0, 20.0])) / L
            assert [float(r[k]) for k in ("cx", "cy", "cz")] == pytest.approx(list(c), abs=1e-9)
    # exit: the last node leaves x < 25 at 5.5 + step - 2 = 25, between frames 20 and 22
    assert 1.25 <= float(rows[0]["exit_time"]) <= 1.45


def test_solute_maps_planes_and_mean(maps, run, tmp_path):
    out = tmp_path / "fig12"
    rows = maps.make_figure(run["dir"], out, 12, (0.31, 0.62, 0.93))
    assert (out / "fig12.png").stat().st_size > 5000
    assert len(_rows(out / "fig12.csv")) == 6
    # nearest solute frames (every 3 steps) to 10.6, 13.7, 16.8
    assert [r["step"] for r in rows] == [12, 12, 15, 15, 18, 18]
    for r in rows:
        step = r["step"]
        ins = _inside(step).astype(bool)
        assert r["c_mean_inside"] == pytest.approx(_conc(step)[ins].mean(), rel=1e-12)
        assert r["inside_nodes"] == ins.sum()
        cx = 5.5 + step
        if r["plane"] == "y":  # y = 2 is a node plane: that plane alone
            assert r["plane_at"] == pytest.approx(0.0, abs=1e-9)
            z = np.nonzero(ins[:, 2, :])[1]
            xs = np.nonzero(ins[:, 2, :])[0]
            cmax = (0.001 * step * (1 + (xs - 20.0) / 10 + (z - 20.0) / 40)).max()
        else:  # x = cx half-way between two node planes: c exact (linear), inside on both
            assert r["plane_at"] == pytest.approx((cx - 20.0) / L, abs=1e-9)
            both = ins[int(cx - 0.5)] & ins[int(cx + 0.5)]
            z = np.nonzero(both)[1]
            cmax = (0.001 * step * (1 + (cx - 20.0) / 10 + (z - 20.0) / 40)).max()
        assert r["c_max_plane"] == pytest.approx(cmax, rel=1e-12)
        assert r["membrane_steps"] == {12: "12", 15: "14-16", 18: "18"}[step]


def test_plane_section_of_a_sphere(maps):
    x, tri = octahedron_sphere(4)
    seg = maps.plane_section(x, tri, 1, 0.3)
    assert seg.shape[1:] == (2, 3) and len(seg) > 20
    assert np.allclose(seg[..., 1], 0.3)
    r = np.linalg.norm(seg[..., [0, 2]], axis=-1)  # on the circle of radius sqrt(1 - 0.09)
    assert np.all(r <= np.sqrt(1 - 0.09) + 1e-12) and np.all(r > 0.97 * np.sqrt(1 - 0.09))


def test_bad_input(maps, run, tmp_path):
    out = tmp_path / "never"
    with pytest.raises(CaseError, match=r"^--times: t U/l = 5 is outside the run's membrane"):
        maps.make_figure(run["dir"], out, 10, (0.3, 5.0))
    with pytest.raises(CaseError, match=r"^--times: t U/l = -2 is outside"):
        maps.make_figure(run["dir"], out, 12, (-2.0,))
    with pytest.raises(CaseError, match=r"^--figure: 8 is not one of"):
        maps.make_figure(run["dir"], out, 8)
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("case.resolved.json", "run.h5", "membrane.h5"):
        (bare / name).write_bytes((run["dir"] / name).read_bytes())
    with pytest.raises(CaseError, match=r"^RUN_DIR: .* has no transport.h5"):
        maps.make_figure(bare, out, 12)
    (bare / "membrane.h5").unlink()
    with pytest.raises(CaseError, match=r"^RUN_DIR: .* has no membrane.h5"):
        maps.make_figure(bare, out, 10)
    with pytest.raises(CaseError, match=r"^RUN_DIR: .* is not a folder"):
        maps.make_figure(tmp_path / "missing", out, 10)
    assert not out.exists()
    with pytest.raises(SystemExit, match="^error: --times"):
        maps.main([str(run["dir"]), "--out", str(out), "--figure", "10", "--times", "9"])
    assert not out.exists()
    with h5py.File(run["dir"] / "membrane.h5", "r") as f:  # the run folder was only read
        assert len([k for k in f["mesh"] if k.isdigit()]) == 16
