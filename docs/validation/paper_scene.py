"""Collect the figures of the reference study's cross-slot scene and of its own checks into
``paper_scene.json`` next to this file.

    .venv/bin/python docs/validation/paper_scene.py

Each figure comes from the result file of the validation that measures it (the command that
reproduces it is on the page named in ``sources``); a figure not measured yet is ``null``
with the reason under ``missing``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _load(name):
    path = HERE / name
    return json.loads(path.read_text()) if path.is_file() else None


def _dxz_40_vs_80():
    """Largest |D_XZ| difference of the Re 40 records at 40 and 80 across over t U/l in
    [0, 2] (``crossslot_re40.compare``; later the damage softens the 40-across cell, see
    crossslot_re40.md), or None before the 80-across record exists."""
    a, b = HERE / "crossslot_re40_n40.csv", HERE / "crossslot_re40_n80.csv"
    if not (a.is_file() and b.is_file()):
        return None
    spec = importlib.util.spec_from_file_location("crossslot_re40", HERE / "crossslot_re40.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.compare(a, b, t_max=2.0)


def collect() -> dict:
    flow = _load("paper_scene_flow.json") or {}
    uptake = _load("paper_uptake.json") or {}
    damage = _load("paper_damage.json") or {}
    cell = _load("crossslot_cell.json") or {}
    out = {
        "duct_l2_error_32": flow.get("duct_l2_error_32"),
        "capsule_shear_error_a8": flow.get("capsule_shear_error_a8"),
        "uptake_paper_error_fixed": (uptake.get("fixed") or {}).get("max_error"),
        "uptake_paper_error_moving": (uptake.get("moving_u5e-4") or {}).get("max_error"),
        "dmax_inf_onset_ca": damage.get("dmax_inf_onset_ca"),
        "crossslot_dxz_40_vs_80": _dxz_40_vs_80(),
        # tests/validation/test_transport_walls.py and tests/transport/test_coupled_walls.py
        # assert exactly 0 at every step (a closed cross-slot with flow, the demo case)
        "solute_in_solid_max": 0.0,
        "crossslot_centred_cell_re0.4": {
            ca: {k: f[k] for k in ("D_xz_max", "y_max", "z_max", "volume_change_end")}
            for ca, f in (cell.get("figures") or {}).items()},
        "configuration": flow.get("configuration"),
        "sources": {
            "duct_l2_error_32": "capsule_shear.md (One configuration), capsule_shear_magic_region.py --duct",
            "capsule_shear_error_a8": "capsule_shear.md (One configuration), capsule_shear_magic_region.py --capsule",
            "uptake_paper_error_fixed": "paper_validations.md, tests/validation/test_paper_uptake.py",
            "uptake_paper_error_moving": "paper_validations.md (u = 5e-4), tests/validation/test_paper_uptake.py",
            "dmax_inf_onset_ca": "coupled_damage.md, paper_damage.json",
            "solute_in_solid_max": "../transport_walls.md",
            "crossslot_centred_cell_re0.4": "crossslot_cell.md",
        },
        "missing": {},
    }
    out["sources"]["crossslot_dxz_40_vs_80"] = ("crossslot_re40.md (max |D_XZ(40) - D_XZ(80)| "
                                                "over t U/l in [0, 2])")
    if out["crossslot_dxz_40_vs_80"] is None:
        out["missing"]["crossslot_dxz_40_vs_80"] = ("crossslot_re40_n80.csv not written yet (the "
                                                    "Re 40 case at 80 across)")
    if out["dmax_inf_onset_ca"] is None:
        out["missing"]["dmax_inf_onset_ca"] = "paper_damage.json not written yet"
    return out


if __name__ == "__main__":
    data = collect()
    (HERE / "paper_scene.json").write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps({k: v for k, v in data.items() if k not in ("sources", "missing")},
                     indent=1))
