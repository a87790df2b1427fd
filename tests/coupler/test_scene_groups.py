"""The cross-slot scene given in the reference study's groups (coupler.groups, issue 10 points 1-2).

The groups round-trip through the lattice tables to 1e-12, every refusal names its key and
leaves an existing run folder untouched, ``cellflow plan`` prints the lattice values of the
shipped cases, and a tiny coupled run writes the groups and the lattice values.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from coupler.__main__ import main
from coupler.config import case_from_dict, load_case
from runtime.errors import CaseError
from coupler.groups import (CrossSlotGroups, expand_case, faxen_speed_ratio, groups_from_sections,
                            membrane_stability, time_origin)

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "cases" / "paper"
CASES = ("re0.4", "re40", "re80")
PEAK = 2.09626  # u_max / U of the square duct (tests/data/README.md)
CS = math.sqrt(1.0 / 3.0)


def _paper(name: str, **case) -> dict:
    data = tomllib.loads((PAPER / f"{name}.toml").read_text())
    data["case"].update(case)
    return data


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def _write(data: dict, path: Path) -> Path:
    lines = []
    for table, body in data.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {_value(v)}" for k, v in body.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("n", [40, 80])
def test_groups_round_trip(name, n):
    """The lattice tables give back every group to 1e-12 (40 and 80 across)."""
    data = _paper(name, nodes_across=n)
    out = expand_case(data)
    g = out["case"]["groups"]
    back = groups_from_sections(out["flow"], out["membrane"], out["transport"])
    for key in ("re", "ca", "lambda_mu", "a_over_l", "C", "kc", "Y_D", "Y_C", "kp", "pe",
                "start", "offset", "nodes_across", "tau", "mach", "arm_length", "refinement",
                "eta"):
        assert back[key] == pytest.approx(g[key], rel=1e-12, abs=1e-14), key
    assert g["re"] == data["case"]["re"] and g["lambda_mu"] == data["case"]["lambda_mu"]
    L = out["case"]["lattice"]
    # the run lasts t_end l/U after the estimated t = 0, to one step
    run_t = (out["coupling"]["steps"] - L["t0_step"]) / L["steps_per_t"]
    assert 0.0 <= run_t - g["t_end"] < 1.0 / L["steps_per_t"]
    spin = out["flow"]["spinup_steps"]
    assert abs(spin / L["steps_per_t"] - g["spinup"]) <= 0.5 / L["steps_per_t"]
    # the study's mesh at 80 across: 8192 triangles / 4098 nodes, edge ~ the lattice spacing
    if n == 80:
        assert (L["refinement"], L["membrane_nodes"], L["triangles"]) == (5, 4098, 8192)
    assert 0.7 < L["mean_edge"] < 1.42


def test_viscous_membrane_round_trip():
    """eta and mu'_s/mu_s come back; an explicit Maxwell time is kept (t_M U/l)."""
    data = _paper("re0.4", nodes_across=40, eta=10.0, maxwell_time=0.03)
    out = expand_case(data)
    back = groups_from_sections(out["flow"], out["membrane"], out["transport"])
    assert back["eta"] == pytest.approx(10.0, rel=1e-12)
    assert back["mu_dil_ratio"] == pytest.approx(3.0, rel=1e-12)
    L = out["case"]["lattice"]
    assert out["membrane"]["viscosity"]["maxwell_time"] == pytest.approx(0.03 * L["steps_per_t"],
                                                                         rel=1e-12)


def test_lattice_values_by_hand():
    """The Re 40 case at 80 across against the definitions written out here."""
    out = expand_case(_paper("re40"))
    L = out["case"]["lattice"]
    U = 0.1 * CS / PEAK                      # Ma = u_max / c_s = 0.1
    nu = U * 80 / 40.0                       # Re = U W / nu, W = 80
    a = 0.4 * 40
    D = U * a / 20.0                         # Pe = U a / D
    G = nu * U / 0.2                         # Ca = mu U / G_s, rho = 1
    want = {"u_mean": U, "tau_out": 0.5 + 3 * nu, "tau_in": 0.5 + 15 * nu, "G_s": G,
            "k_c": 0.004 * G * a * a, "diffusivity": D, "k_p": 0.17 * D / a, "radius": a,
            "tau_solute": 0.5 + 4 * D, "steps_per_t": 40 / U}
    for k, v in want.items():
        assert L[k] == pytest.approx(v, rel=1e-12), k
    assert L["shape"] == [400, 80, 400]
    # the cell centre 2 l from the inlet layer, 0.02 l off the axis along +z
    assert L["center"] == pytest.approx([80.0, 39.5, 199.5 + 0.8], rel=1e-12)
    assert out["membrane"]["mesh"]["center"] == L["center"]


def test_faxen_speed_of_a_sphere_on_the_duct_axis():
    """The surface average of the duct profile over a small sphere is Faxen's u(0) + a^2/6 lap u:
    checks the constant of faxen_speed_ratio against the series solution (O((a/l)^4) left)."""
    from flow_lbm.geometry import square_duct_profile, square_duct_flow_rate

    l, G, mu = 1.0, 1.0, 1.0
    U = square_duct_flow_rate(l, G, mu) / (2 * l) ** 2
    k = np.arange(4000) + 0.5  # Fibonacci sphere: near-uniform points, deterministic
    zc = 1 - 2 * k / 4000
    phi = math.pi * (1 + 5 ** 0.5) * k
    for r in (0.05, 0.1):
        y = r * np.sqrt(1 - zc ** 2) * np.cos(phi)
        z = r * zc
        avg = square_duct_profile(y, z, l, G, mu, nterms=301).mean()
        assert avg / U == pytest.approx(faxen_speed_ratio(r), rel=3e-5), r
    assert faxen_speed_ratio(0.0) == PEAK


def test_kernel_factors_of_the_stability_estimate():
    """Peskin's conditions fix the kernel factors at the ends: T(0) = 1 (zeroth moment),
    T(pi) = 0 (even and odd nodes carry 1/2 each), m = sum phi^2 = 3/8; N(0) = 1."""
    from coupler.groups import _kernel_transfer

    k, T, N, m = _kernel_transfer("peskin4")
    assert m == pytest.approx(3.0 / 8.0, abs=1e-12)
    assert T[-1] == pytest.approx(0.0, abs=1e-9) and k[-1] == pytest.approx(math.pi)
    assert T[0] == pytest.approx(1.0, abs=2e-4) and N[0] == pytest.approx(1.0, abs=2e-2)
    assert np.all(np.diff(T) < 0) and np.all(np.diff(N) < 0)


def test_membrane_stability_estimate():
    """The ratio is max_k of the smaller of the inertial and viscous ratios, at the reported k."""
    from coupler.groups import _kernel_transfer

    k, T, N, m = _kernel_transfer("peskin4")
    s = membrane_stability(G_s=1e-2, C=1.0, k_c=0.0, mu_in=0.1, mu_out=0.2, edge=0.8)
    S = 4e-2 * k * k
    inertial = 0.5 * np.sqrt(S * T * m)
    viscous = S * T * N / (4 * k * 0.3)
    want = np.minimum(inertial, viscous)
    assert s["ratio"] == pytest.approx(want.max(), rel=1e-12)
    i = int(np.argmax(want))
    assert s["k"] == k[i] and s["inertial"] == pytest.approx(inertial[i], rel=1e-12)
    # a coarse mesh (edge 2 dx) only has modes k <= pi/2; bending sets S when k_c k^2 > K + G
    b = membrane_stability(G_s=1e-3, C=1.0, k_c=1e-1, mu_in=0.1, mu_out=0.2, edge=2.0)
    assert b["k"] <= math.pi / 2 and b["bending_bound"]
    assert b["stiffness"] == pytest.approx(1e-1 * b["k"] ** 4, rel=1e-12)


REFUSALS = [
    # (case overrides, flow overrides, what the one-line error starts with: a regex)
    (dict(tau=0.503, mach=None), {}, "case.tau: outer relaxation time"),
    (dict(tau=0.508, mach=None, lambda_mu=0.5), {}, "case.tau: inner"),
    (dict(nodes_across=16, re=80.0, lambda_mu=7.0), {"collision": "bgk"}, "case.mach: outer"),
    (dict(tau=1.0, mach=None), {}, "case.tau: Mach number"),
    (dict(mach=0.12), {}, "case.mach: Mach number"),
    (dict(nodes_across=16, re=80.0, lambda_mu=7.0), {}, "case.nodes_across: 16 across is too"),
    (dict(nodes_across=16, refinement=0), {}, "case.refinement:"),
    (dict(nodes_across=16, refinement=6), {}, "case.refinement:"),
    (dict(nodes_across=40, ca=1e-4), {}, "case.mach: the membrane is beyond"),
    (dict(nodes_across=40, eta=10.0, maxwell_time=1e-4), {},
     r"case\.maxwell_time: .* shorter than 2"),
    (dict(nodes_across=40, eta=10.0, maxwell_time=0.005), {}, r"case\.maxwell_time: .* too stiff"),
    (dict(nodes_across=40, arm_length=2.0), {}, "case.arm_length: the cell does not fit"),
    (dict(nodes_across=40, start=0.3), {}, "case.start:"),
    (dict(nodes_across=40, a_over_l=0.97), {}, "case.a_over_l:"),
    (dict(nodes_across=40, tau=0.6), {}, "case.tau: give exactly one"),
    (dict(nodes_across=40, bogus=1.0), {}, "case.bogus: unknown key"),
    (dict(nodes_across=40, pe=100.0), {}, r"case\.pe: the solute's cell Peclet number U/D = Pe/a = 12\.5"),
    (dict(nodes_across=40), {"tau": 0.6}, "flow.tau: set by the groups"),
]


@pytest.mark.parametrize("case,flow,key", REFUSALS, ids=[r[2].split(":")[0] + str(i)
                                                         for i, r in enumerate(REFUSALS)])
def test_refusals_name_the_key_before_anything_is_written(tmp_path, capsys, case, flow, key):
    data = _paper("re40", **case)
    data["case"] = {k: v for k, v in data["case"].items() if v is not None}
    data["flow"].update(flow)
    with pytest.raises(CaseError) as err:
        case_from_dict(data)
    assert re.match(key, str(err.value)), str(err.value)
    assert "\n" not in str(err.value)
    # `cellflow run --force` into an existing folder: refused, the folder untouched
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"earlier": true}\n')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    path = _write(data, tmp_path / "bad.toml")
    assert main(["run", str(path), "--out", str(out), "--force", "--transport", "inprocess",
                 "--quiet"]) == 2
    assert re.match(f"error: {key}", capsys.readouterr().err)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_case_table_alone_makes_the_whole_scene():
    """[case] alone: every participant's table comes from the groups ([cell] as alias too)."""
    table = dict(scene="crossslot", re=40.0, lambda_mu=5.0, pe=20.0, mach=0.1, nodes_across=40)
    case = case_from_dict({"case": table})
    assert case.roles == ("flow", "membrane", "transport")
    assert case.sections["membrane"]["mesh"]["refinement"] == 4
    assert case.coupling.steps == case.extra["case"]["lattice"]["steps"]
    cell = case_from_dict({"case": table, "cell": {"output_every": 5}})
    assert cell.sections["membrane"]["G_s"] == case.sections["membrane"]["G_s"]
    assert cell.sections["membrane"]["output_every"] == 5


def test_coupling_steps_come_from_t_end():
    data = _paper("re40", nodes_across=40)
    data["coupling"]["steps"] = 10
    with pytest.raises(CaseError, match=r"^coupling\.steps: set by case\.t_end"):
        case_from_dict(data)
    del data["coupling"]["steps"]
    case = case_from_dict(data, steps=7)  # the command line's --steps still overrides
    assert case.coupling.steps == 7


def test_maxwell_time_accuracy_warning():
    """The automatic Maxwell time at Re 40, eta = 40 is long against l/U: a warning says so
    (0.25 l/U at 80 across; 0.002 l/U at Re 0.4)."""
    from flow_lbm.units import AccuracyWarning

    with pytest.warns(AccuracyWarning, match=r"case\.maxwell_time: t_M U/l"):
        expand_case(_paper("re40", eta=40.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expand_case(_paper("re0.4", eta=40.0))


def test_descriptive_case_table_unchanged():
    """A [case] without scene = "crossslot" (the demo) stays descriptive."""
    case = load_case(ROOT / "cases" / "demo.toml")
    assert case.extra["case"]["re"] == 40.0 and "lattice" not in case.extra["case"]
    assert case.sections["flow"]["tau"] == 0.53


@pytest.mark.parametrize("name", CASES)
def test_plan_prints_groups_and_lattice_values(name, capsys):
    assert main(["plan", str(PAPER / f"{name}.toml")]) == 0
    text = capsys.readouterr().out
    g = CrossSlotGroups(**{k: v for k, v in tomllib.loads(
        (PAPER / f"{name}.toml").read_text())["case"].items()})
    if g.tau is not None:
        nu = (g.tau - 0.5) / 3
        U = g.re * nu / 80
    else:
        U = g.mach * CS / PEAK
        nu = U * 80 / g.re
    assert f"U = {U:.6g}," in text
    assert f"tau_out = {0.5 + 3 * nu:.6g}," in text
    assert f"tau_in = {0.5 + 3 * g.lambda_mu * nu:.6g}" in text
    assert f"G_s = {nu * U / g.ca:.6g}," in text
    assert f"D = {U * 16 / g.pe:.6g}" in text
    assert "refinement 5 (4098 nodes, 8192 triangles" in text
    assert f"Re = {g.re:g}, Ca = 0.2, lambda_mu = {g.lambda_mu:g}" in text
    assert "participants: flow (flow" in text and "mpiexec" in text


def test_tiny_coupled_run_writes_groups_and_lattice_values(tmp_path):
    """The Re 40 case at 16 across with a 66-node mesh: a few coupled steps in-process (Pe 10:
    the shipped Pe 20 is refused at 16 across, cell Peclet number 6.25)."""
    data = _paper("re40", nodes_across=16, refinement=2, spinup=0.5, pe=10.0, t_end=1.0)
    for role in ("flow", "membrane", "transport"):
        data[role]["output_every"] = 0
    data["membrane"]["diagnostics_every"] = 1
    data["coupling"].update(checkpoint_every=0, plots=False)
    path = _write(data, tmp_path / "tiny.toml")
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess", "--steps", "3",
                 "--quiet"]) == 0
    stored = json.loads((out / "case.resolved.json").read_text())
    res = stored["extra"]["case"]
    assert res["groups"]["re"] == 40.0 and res["groups"]["ca"] == 0.2
    assert res["groups"]["nodes_across"] == 16 and res["lattice"]["membrane_nodes"] == 66
    assert stored["sections"]["membrane"]["G_s"] == res["lattice"]["G_s"]
    assert stored["sections"]["flow"]["tau"] == res["lattice"]["tau_out"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 3
    assert summary["final"]["membrane.volume"] > 0
    # after a spin-up of l/(2U) the membrane moves with the flow (+x, towards the cross-slot)
    cx0 = res["lattice"]["center"][0]
    dx = summary["final"]["membrane.cx"] - cx0
    assert 0.0 < dx < 3 * 1.2 * res["lattice"]["u_mean"] * PEAK
    t0 = time_origin(out)
    assert t0["time"] is None and t0["estimate"] == res["lattice"]["t0_step"]


def test_time_origin_from_the_diagnostics(tmp_path):
    """t = 0 where the leading edge cx + a1/2 crosses x = -l, interpolated between rows."""
    from runtime.output import RunWriter

    target = 50.0
    (tmp_path / "case.resolved.json").write_text(json.dumps({"extra": {"case": {"lattice": {
        "x_minus_l": target, "t0_step": 30, "steps_per_t": 100.0}}}}))
    with RunWriter(tmp_path, "run") as w:
        for s in range(60):
            cx = 20.3 + 0.5 * s          # cx + 8 reaches 50 at step 43.4, time = step + 1
            w.diagnostics(s, float(s + 1), **{"membrane.cx": cx, "membrane.a1": 16.0})
    got = time_origin(tmp_path)
    assert got["time"] == pytest.approx(44.4, abs=1e-12) and got["from"] == "cx + a1/2"


def test_time_origin_between_fresh_rows_of_held_diagnostics(tmp_path):
    """Diagnostics every 5 steps, held in between: t = 0 is interpolated between the fresh
    rows (x_max = 20.3 + 0.5 s reaches 50 at step 59.4), not at the held row before the next."""
    from runtime.output import RunWriter

    (tmp_path / "case.resolved.json").write_text(json.dumps({"extra": {"case": {"lattice": {
        "x_minus_l": 50.0, "t0_step": 30, "steps_per_t": 100.0}}}}))
    with RunWriter(tmp_path, "run") as w:
        for s in range(80):
            fresh = s - s % 5
            w.diagnostics(s, float(s), **{"membrane.x_max": 20.3 + 0.5 * fresh})
    got = time_origin(tmp_path)
    assert got["time"] == pytest.approx(59.4, abs=1e-12) and got["from"] == "x_max"


def _scaled_membrane_case(tmp_path, factor: float, steps: int):
    """The Re 40 case at 16 across (refinement 3) with G_s and k_c times ``factor``, flow and
    membrane only, given in lattice units (the groups would refuse it)."""
    data = expand_case(_paper("re40", nodes_across=16, refinement=3, spinup=0.5, pe=10.0))
    lat = data["case"]["lattice"]
    mem = data["membrane"]
    mem["G_s"] *= factor
    mem["bending"]["k_c"] *= factor
    mem["diagnostics_every"] = 1
    for role in ("flow", "membrane"):
        data[role]["output_every"] = 0
    del data["transport"]
    data["case"] = {"description": "scaled stiffness"}
    data["coupling"] = {"steps": steps, "plots": False, "transport": "inprocess"}
    ratio = membrane_stability(G_s=mem["G_s"], C=1.0, k_c=mem["bending"]["k_c"],
                               mu_in=lat["mu_in"], mu_out=lat["mu_out"],
                               edge=lat["mean_edge"])["ratio"]
    return case_from_dict(data), ratio


@pytest.mark.slow
def test_stability_estimate_brackets_the_onset(tmp_path):
    """Below the estimate's onset the run is stable, above it the membrane force blows up
    within a few steps (docs/paper_scene.md: stable at ratio 0.62 and 0.74, unstable from 0.88;
    21 s on 2 idle cores)."""
    from coupler.launch import run_case
    from coupler.participant import ParticipantFailed

    case, ratio = _scaled_membrane_case(tmp_path, 1024.0, 400)
    assert 0.55 < ratio < 0.7
    summary = run_case(case, tmp_path / "stable", progress=False)
    assert abs(summary["final"]["membrane.volume_change"]) < 0.01
    case, ratio = _scaled_membrane_case(tmp_path, 4096.0, 400)
    assert 1.1 < ratio < 1.4
    with pytest.raises(ParticipantFailed, match="membrane force"):
        run_case(case, tmp_path / "unstable", progress=False)


@pytest.mark.slow
def test_time_origin_estimate_against_a_run(tmp_path):
    """The Faxen-speed estimate of the step of t = 0 against the run's own diagnostics, Re 40 at
    16 across (flow and membrane, spin-up 10 l/U): measured 249.6, estimated 234, 0.054 l/U
    early (24 across: 370.8 against 356, 0.034 l/U); about a minute."""
    from coupler.launch import run_case

    data = _paper("re40", nodes_across=16, refinement=3, pe=10.0)
    for role in ("flow", "membrane"):
        data[role]["output_every"] = 0
    data["membrane"]["diagnostics_every"] = 1
    del data["transport"]
    data["flow"]["background"] = "off"
    data["coupling"] = {"plots": False, "transport": "inprocess"}
    case = case_from_dict(data, steps=320)
    run_case(case, tmp_path / "run", progress=False)
    got = time_origin(tmp_path / "run")
    lat = case.extra["case"]["lattice"]
    assert got["time"] is not None
    early = (got["time"] - lat["t0_step"]) / lat["steps_per_t"]
    assert 0.0 < early < 0.1, early
