"""Malformed cases on the real command lines: one error line naming the key, nothing touched.

Each case is a shipped case file (``cases/*.toml``) with one or two keys changed, run as a
subprocess of the command a user types (``cellflow run``, ``python -m flow_lbm``,
``python -m membrane_fem``, ``python -m transport_lbm``) with ``--force`` on an output folder
that holds an earlier run. Every one must exit with status 2 (a case error), print exactly one
``error: <key>: ...`` line on stderr (warnings aside) and no traceback, and leave the folder
byte for byte as it was: the case is validated in full, physical feasibility included (Mach
number, sizes, the cell inside the fluid, relaxation times), before ``--force`` removes
anything. A subprocess costs ~1.5 s (imports), so a representative third runs by default and
the rest is marked ``slow``.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.infra.casefiles import DELETE, dump_toml, mutate

ROOT = Path(__file__).resolve().parents[2]

CELLFLOW = Path(sys.executable).parent / "cellflow"  # the installed script
COMMANDS = {
    "cellflow": ([str(CELLFLOW)] if CELLFLOW.exists() else [sys.executable, "-m", "coupler"])
    + ["run", "{case}", "--out", "{out}", "--force", "--quiet"],
    "replay": ([str(CELLFLOW)] if CELLFLOW.exists() else [sys.executable, "-m", "coupler"])
    + ["replay", "{case}", "--role", "membrane", "--recording", "{out}/interface", "--out",
       "{out}", "--force"],
    "flow": [sys.executable, "-m", "flow_lbm", "{case}", "--out", "{out}", "--force", "--quiet"],
    "membrane": [sys.executable, "-m", "membrane_fem", "{case}", "--out", "{out}", "--force"],
    "transport": [sys.executable, "-m", "transport_lbm", "{case}", "--out", "{out}", "--force",
                  "--quiet"],
}


def snapshot(folder: Path) -> dict:
    """Every path under ``folder`` with its bytes (None for a folder)."""
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(folder.rglob("*"))}


def earlier_run(folder: Path) -> dict:
    folder.mkdir()
    (folder / "summary.json").write_text('{"steps": 7}\n')
    (folder / "checkpoints").mkdir()
    (folder / "checkpoints" / "flow.ckpt.h5").write_bytes(bytes(range(256)) * 8)
    return snapshot(folder)


def run_cli(kind: str, data: dict, tmp_path: Path):
    case = tmp_path / "case.toml"
    case.write_text(dump_toml(data))
    out = tmp_path / "out"
    before = earlier_run(out)
    cmd = [a.format(case=case, out=out) for a in COMMANDS[kind]]
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=240)
    return proc, before, snapshot(out)


def slow(*args):
    return pytest.param(*args, marks=pytest.mark.slow)


# (command, shipped case, changes, key the error line must start with)
TABLE = [
    # coupled: physical feasibility, checked by the participants' adapters before the folder
    ("cellflow", "demo.toml", {"flow.u_mean": 0.03, "flow.re": 0.0}, "flow.u_mean"),
    slow("cellflow", "demo.toml", {"flow.u_mean": 0.0, "flow.tau": 0.8}, "flow.re"),
    ("cellflow", "demo.toml", {"membrane.mesh.radius": 9.0}, "membrane.mesh.radius"),
    ("cellflow", "demo.toml", {"membrane.mesh.center": [200.0, 7.5, 32.5]},
     "membrane.mesh.center"),
    slow("cellflow", "demo.toml", {"membrane.mesh.center": [5.0, 7.5, 5.0]},
         "membrane.mesh.center"),
    ("cellflow", "demo.toml", {"flow.viscosity_ratio": 0.1}, "flow.viscosity_ratio"),
    slow("cellflow", "demo.toml", {"flow.tau": 0.5}, "flow.tau"),
    ("cellflow", "demo.toml", {"flow.re": -40.0}, "flow.re"),
    slow("cellflow", "capsule_shear.toml", {"membrane.mesh.radius": 30.0},
         "membrane.mesh.radius"),
    slow("cellflow", "capsule_shear.toml", {"flow.shear_rate": 0.01}, "flow.shear_rate"),
    # coupled: types (a string or a non-integral float for an integer, non-finite numbers)
    ("cellflow", "demo.toml", {"flow.resolution": "16"}, "flow.resolution"),
    ("cellflow", "demo.toml", {"flow.spinup_steps": 2.5}, "flow.spinup_steps"),
    slow("cellflow", "demo.toml", {"flow.resolution": 16.5}, "flow.resolution"),
    ("cellflow", "demo.toml", {"membrane.output_every": "x"}, "membrane.output_every"),
    slow("cellflow", "demo.toml", {"membrane.diagnostics_every": 2.5},
         "membrane.diagnostics_every"),
    slow("cellflow", "demo.toml", {"membrane.initial_damage": "half"}, "membrane.initial_damage"),
    slow("cellflow", "demo.toml", {"membrane.mesh.refinement": 2.5}, "membrane.mesh.refinement"),
    slow("cellflow", "capsule_shear.toml", {"flow.shape": [64, 48, 97.5]}, "flow.shape"),
    ("cellflow", "demo.toml", {"flow.tau": math.inf}, "flow.tau"),
    slow("cellflow", "demo.toml", {"coupling.steps": 10.5}, "coupling.steps"),
    # coupled: ranges and names
    slow("cellflow", "demo.toml", {"coupling.steps": 0}, "coupling.steps"),
    slow("cellflow", "demo.toml", {"membrane.G_s": -1.0}, "membrane.G_s"),
    slow("cellflow", "demo.toml", {"membrane.damage.Y_C": 0.0}, "membrane.damage.Y_C"),
    slow("cellflow", "demo.toml", {"transport.diffusivity": -0.01}, "transport.diffusivity"),
    slow("cellflow", "demo.toml", {"flow.tua": 0.53}, "flow.tua"),
    ("replay", "demo.toml", {"membrane.mesh.radius": 9.0}, "membrane.mesh.radius"),
    # stand-alone flow
    ("flow", "duct.toml", {"scene.resolution": "16"}, "scene.resolution"),
    slow("flow", "duct.toml", {"scene.resolution": 16.5}, "scene.resolution"),
    slow("flow", "duct.toml", {"run.steps": 2.5}, "run.steps"),
    ("flow", "duct.toml", {"scene.re": -10.0}, "scene.re"),
    slow("flow", "crossslot_re40.toml", {"scene.u_mean": 0.05, "flow.tau": 0.6}, "scene.re"),
    slow("flow", "duct.toml", {"flow.tau": 0.501}, "flow.tau"),
    slow("flow", "duct.toml", {"scene.wall_offset": 1.5}, "scene.wall_offset"),
    # stand-alone membrane
    ("membrane", "membrane_inflation.toml", {"membrane.bending": {"k_c": 0.4}},
     "membrane.bending"),
    ("membrane", "membrane_kinematics.toml", {"scene.kinematics.steps": "200"},
     "scene.kinematics.steps"),
    slow("membrane", "membrane_kinematics.toml", {"scene.kinematics.steps": 20.5},
         "scene.kinematics.steps"),
    slow("membrane", "membrane_kinematics.toml", {"membrane.mesh.refinement": 9},
         "membrane.mesh.refinement"),
    slow("membrane", "membrane_kinematics.toml",
         {"membrane.mesh.kind": "file", "membrane.mesh.file": "missing.stl"},
         "membrane.mesh.file"),
    slow("membrane", "membrane_viscous.toml", {"membrane.viscosity.maxwell_time": 0.0},
         "membrane.viscosity.maxwell_time"),
    # stand-alone transport
    ("transport", "transport_sphere_uptake.toml", {"lattice.shape": [26, 26, 26.5]},
     "lattice.shape[2]"),
    slow("transport", "transport_sphere_uptake.toml", {"transport.diffusivity": "one"},
         "transport.diffusivity"),
    slow("transport", "transport_sphere_uptake.toml", {"run.steps": 0}, "run.steps"),
    ("transport", "transport_sphere_uptake.toml", {"membrane.radius": 20.0}, "membrane.radius"),
]


def _id(p):
    v = p.values if hasattr(p, "values") else p
    return f"{v[0]}-{v[1].removesuffix('.toml')}-{'+'.join(v[2])}"


@pytest.mark.parametrize("kind, base, changes, key", TABLE, ids=[_id(p) for p in TABLE])
def test_malformed_case_is_refused_before_anything_is_touched(kind, base, changes, key,
                                                              tmp_path):
    proc, before, after = run_cli(kind, mutate(base, changes), tmp_path)
    err = proc.stderr.strip().splitlines()
    errors = [line for line in err if line.startswith("error:")]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr[-2000:]
    assert len(errors) == 1 and errors[0].startswith(f"error: {key}: "), err
    assert all(line.startswith(("error:", "warning:")) for line in err), err
    assert after == before, "the earlier run in --out was changed"


def test_table_size():
    """The issue asks for at least 25 malformed cases, coupled and stand-alone."""
    kinds = {(p.values if hasattr(p, "values") else p)[0] for p in TABLE}
    assert len(TABLE) >= 25 and kinds == set(COMMANDS)


@pytest.mark.slow
def test_flow_and_transport_without_membrane_is_accepted(tmp_path):
    """Not malformed: a scene with flow and solute but no cell runs (a passive scalar)."""
    data = mutate("demo.toml", {"membrane": DELETE, "coupling.steps": 3,
                                "coupling.transport": "inprocess",
                                "coupling.checkpoint_every": 0, "flow.spinup_steps": 0})
    case = tmp_path / "case.toml"
    case.write_text(dump_toml(data))
    cmd = [a.format(case=case, out=tmp_path / "out") for a in COMMANDS["cellflow"]]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300,
                          env=dict(os.environ, NUMBA_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "out" / "transport.h5").is_file()
