"""A cell in the cross-slot at Re 0.4 (docs/validation/crossslot_cell.md).

The shipped case ``cases/paper/re0.4.toml`` (the study's viscous regime: Re 0.4,
``lambda_mu = 0.5``, ``a/l = 0.4``, Skalak C = 1, ``k_c/(G_s a^2) = 0.004``, hyperelastic) at
16 nodes across 2l (a = 3.2, 258-node mesh, mean edge 0.77), the cell centred (``offset = 0``),
flow and membrane only: damage off (``case.damage = false``; it would soften the membrane, so
the shape is that of the undamaged cell) and no solute (it does not act on the shape). The
scene is mirror-symmetric about ``y = y_c`` and ``z = z_c``; the stagnation point
``(x_c, y_c, z_c)`` is a saddle of the flow, attracting along the inlet axis x and repelling
along the outlet axis z, so a perturbation of the cell's z is amplified as it parks.

Slow (``-m slow``): for Ca = 0.1, 0.2, 0.4 the cell is run to ``t U / l = 2`` (t = 0 when its
leading edge reaches ``x = -l``, :func:`coupler.groups.time_origin`); it must have parked at the
stagnation point, its centroid must stay on the symmetry planes, and its D_XZ at the stagnation
point (the maximum over the run and the value at the end) must grow strictly with Ca.
Fast: a centred cell in the inlet arm keeps its centroid on both planes to round-off.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.groups import time_origin
from coupler.launch import run_case
from runtime.output import read_diagnostics

ROOT = Path(__file__).resolve().parents[2]
CASE_FILE = ROOT / "cases" / "paper" / "re0.4.toml"

NODES_ACROSS = 16
CAS = (0.1, 0.2, 0.4)
T_END = 2.0
"""Run length in ``t U / l`` (the converter's estimate of t = 0 is 0.056 l/U early, so the
runs end at 1.943): the cell is then within 0.05 l of the centre."""
PARK_DISTANCE = 0.1
"""Parked: the centroid within this many ``l`` (a quarter of the radius) of the stagnation
point along x (measured 0.034 / 0.038 / 0.046 l at Ca 0.1 / 0.2 / 0.4) ..."""
PARK_SPEED = 0.15
"""... and moving slower than this many ``U``, 8 % of its speed in the arm (1.9 U); measured
0.090 / 0.091 / 0.092 U over the last 0.2 l/U."""
Y_TOLERANCE = 1e-10
"""Largest ``|y - y_c| / l``: the y mirror holds to round-off (measured <= 2.3e-14 l)."""
Z_TOLERANCE = 1e-10
"""Largest ``|z - z_c| / l``: the z mirror holds to round-off too (measured <= 1.7e-12 l,
round-off amplified by the saddle, which repels along z); the membrane's TRT Lambda region
must be mirror-symmetric for this (``flow_lbm.participant.support_box``)."""


def crossslot_cell_case(ca: float, *, nodes_across: int = NODES_ACROSS, t_end: float = T_END,
                        offset: float = 0.0, background_dir: str | None = None,
                        diagnostics_every: int = 10, **case) -> dict:
    """The Re 0.4 case file as a dict: centred cell, ``ca``, flow and membrane only.

    ``case`` overrides further keys of ``[case]`` (e.g. ``spinup``, ``refinement``);
    ``background_dir`` is where the spun-up flow is cached (shared between the Ca).
    """
    data = tomllib.loads(CASE_FILE.read_text())
    data["case"].update(nodes_across=nodes_across, offset=offset, ca=ca, t_end=t_end,
                        damage=False, **case)
    data["flow"]["output_every"] = 0
    if background_dir is not None:
        data["flow"]["background_dir"] = str(background_dir)
    data["membrane"].update(output_every=0, diagnostics_every=diagnostics_every)
    del data["transport"]
    data["coupling"] = {"plots": False, "transport": "inprocess", "checkpoint_every": 0,
                        "cores": 1}
    return data


def run_cell(data: dict, out: Path, steps: int | None = None) -> dict:
    """Run the case ``data`` into ``out``; the series in the study's units.

    Returns
    -------
    dict
        ``t`` (``t U / l``, None where ``t = 0`` was not reached, then ``time`` in steps),
        ``x``, ``y``, ``z`` (centroid minus the stagnation point, in ``l``), ``D_xz``,
        ``volume_change``, and ``lattice`` (the resolved lattice values).
    """
    case = case_from_dict(data, steps=steps)
    run_case(case, out, progress=False)
    lat = json.loads((Path(out) / "case.resolved.json").read_text())["extra"]["case"]["lattice"]
    d = read_diagnostics(Path(out) / "run.h5")
    # the membrane's rows are fresh every diagnostics_every steps and held in between
    every = int(data["membrane"]["diagnostics_every"])
    d = {k: np.asarray(v)[np.asarray(d["step"]) % every == 0] for k, v in d.items()}
    nx, ny, nz = lat["shape"]
    l = lat["l"]
    centre = (0.5 * (nx - 1), 0.5 * (ny - 1), 0.5 * (nz - 1))
    time = np.asarray(d["time"], dtype=float)
    t0 = time_origin(out)["time"]  # interpolated between fresh rows
    return {
        "time": time,
        "t": None if t0 is None else (time - t0) / lat["steps_per_t"],
        "x": (np.asarray(d["membrane.cx"]) - centre[0]) / l,
        "y": (np.asarray(d["membrane.cy"]) - centre[1]) / l,
        "z": (np.asarray(d["membrane.cz"]) - centre[2]) / l,
        "D_xz": np.asarray(d["membrane.D_xz"], dtype=float),
        "volume_change": np.asarray(d["membrane.volume_change"], dtype=float),
        "lattice": lat,
    }


def summarise(r: dict, window: float = 0.2) -> dict:
    """Figures of one run: the largest offsets from the planes, D_XZ (its maximum and its
    value at the end), where and how fast the cell moves at the end (mean over the last
    ``window`` of ``t U / l``; speed in ``U``), the volume change at the end."""
    t = r["t"]
    end = t >= t[-1] - window
    speed = (r["x"][end][-1] - r["x"][end][0]) / (t[end][-1] - t[end][0])
    i = int(np.argmax(r["D_xz"]))
    return {"t_end": float(t[-1]), "y_max": float(np.abs(r["y"]).max()),
            "z_max": float(np.abs(r["z"]).max()), "D_xz_max": float(r["D_xz"][i]),
            "t_at_max": float(t[i]), "x_at_max": float(r["x"][i]),
            "D_xz_end": float(r["D_xz"][-1]), "x_end": float(r["x"][-1]),
            "speed_end": float(speed), "volume_change_end": float(r["volume_change"][-1])}


@pytest.fixture(scope="module")
def background(tmp_path_factory):
    """One spun-up flow for every Ca (the flow does not depend on the membrane)."""
    return tmp_path_factory.mktemp("flow-cache")


@pytest.mark.slow
def test_centred_cell_parks_on_the_planes_and_deforms_more_with_ca(tmp_path, background):
    """Ca 0.1, 0.2, 0.4 to t U/l = 2 at 16 across (docs/validation/crossslot_cell.md:
    D_XZ max 0.308 / 0.363 / 0.448, at the end 0.308 / 0.320 / 0.447; 1.5-2 min per Ca on
    one core)."""
    got = {}
    for ca in CAS:
        r = run_cell(crossslot_cell_case(ca, background_dir=background), tmp_path / f"ca{ca:g}")
        assert r["t"] is not None, f"Ca {ca}: the cell never reached x = -l"
        s = summarise(r)
        got[ca] = s
        assert s["t_end"] >= T_END - 0.1, (ca, s)  # the t = 0 estimate is a little early
        # parked at the stagnation point
        assert abs(s["x_end"]) < PARK_DISTANCE, (ca, s)
        assert abs(s["speed_end"]) < PARK_SPEED, (ca, s)
        # on the symmetry planes
        assert s["y_max"] < Y_TOLERANCE, (ca, s)
        assert s["z_max"] < Z_TOLERANCE, (ca, s)
        # the membrane holds its volume (the IB leak stays small)
        assert abs(s["volume_change_end"]) < 0.05, (ca, s)
    for key in ("D_xz_max", "D_xz_end"):
        values = [got[ca][key] for ca in CAS]
        assert all(b > a for a, b in zip(values, values[1:])), (key, values)
        assert values[0] > 0.05, (key, values)  # stretched along the outlets, not a sphere


def test_centred_cell_stays_on_both_planes_to_round_off(tmp_path):
    """A short run in the inlet arm (short spin-up, 66-node mesh): the centroid keeps
    ``y = y_c`` and ``z = z_c`` to round-off while it moves towards the cross-slot (measured
    |y - y_c| <= 2e-15 l, z - z_c exactly 0 over 150 steps; about 8 s)."""
    data = crossslot_cell_case(0.2, spinup=0.05, refinement=2, diagnostics_every=5)
    r = run_cell(data, tmp_path / "run", steps=150)
    assert np.abs(r["y"]).max() < 1e-12
    assert np.abs(r["z"]).max() < 1e-12
    # it moves towards the cross-slot all the while (faster than U: the flow is still
    # developing after the short spin-up, so no tighter bound)
    lat = r["lattice"]
    assert np.all(np.diff(r["x"]) >= 0.0)
    travelled = (r["x"][-1] - r["x"][0]) * lat["l"]
    assert travelled > 0.5 * lat["u_mean"] * (r["time"][-1] - r["time"][0]), travelled
