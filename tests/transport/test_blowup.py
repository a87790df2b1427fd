"""A transport blow-up stops the run with an InstabilityError naming the transport, the step,
the field, the node and the value (never a CaseError, never a finished run with huge values)."""

import numpy as np
import pytest

from coupler.config import case_from_dict
from runtime.errors import CaseError, InstabilityError
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from transport_lbm.__main__ import main
from transport_lbm.solver import TransportSolver

UNSTABLE = """
[lattice]
shape = [43, 26, 26]

[transport]
diffusivity = 1e-4
collision = "hybrid"

[initial]
kind = "gaussian"
value = 1.0
width = 2.0

[velocity]
kind = "uniform"
value = [0.2, 0.1, 0.0]

[run]
steps = 3000
diagnostics_every = 10
"""


def test_standalone_blowup_is_an_instability(tmp_path, capsys):
    """tau = 0.5004, beta = 0.95, |u| = 0.22: the hybrid scheme amplifies a mode by 1.086 per
    step (transport_lbm.stability). The values stay finite for a long time (before the bound
    check the run ended with exit status 0 and a total solute drift of -4.7e72); the bound
    check stops it at the first check past 10 x the largest initial concentration."""
    case = tmp_path / "case.toml"
    case.write_text(UNSTABLE)
    assert main([str(case), "--out", str(tmp_path / "run"), "--quiet"]) == 3
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1
    assert err[0].startswith("error: numerical instability: transport concentration at step ")
    assert "lattice node (" in err[0] and "|c| above 9.39 = 10 x the largest" in err[0]
    step = int(err[0].split("at step ")[1].split(",")[0])
    assert 0 < step < 3000 and step % 100 == 0


def test_bound_check_names_node_and_value():
    s = TransportSolver((6, 5, 4), 0.05, check_interval=4)
    s.set_concentration(0.5)
    s._src[2][3, 2, 2] = 1e3  # a population far beyond 10 x 0.5
    with pytest.raises(InstabilityError, match=r"transport concentration at step 4, lattice "
                       r"node \(\d, \d, \d\) \(c = [-\d.e+]+, \|c\| above 5 = 10 x"):
        s.step(4)


def test_runtime_velocity_blowup_is_an_instability_not_a_case_error():
    s = TransportSolver((6, 5, 4), 0.05, check_interval=1)
    s.set_velocity([0.01, 0.0, 0.0])
    s.set_concentration(1.0)
    s.step(3)
    u = np.zeros((3, 6, 5, 4))
    u[2, 1, 2, 3] = -0.4
    with pytest.raises(InstabilityError, match=r"transport input flow.velocity at step 3, "
                       r"lattice node \(1, 2, 3\) \(u_z = -0.4") as info:
        s.set_velocity(u)
    assert not isinstance(info.value, CaseError)


def test_coupled_transport_blowup_names_the_transport():
    """A non-finite population put into the coupled transport (cross-slot flow, no membrane)
    is reported at the next check (step 100) as the transport's instability."""
    from coupler.participant import ParticipantFailed

    d = {"coupling": {"steps": 150, "transport": "inprocess"},
         "flow": {"scene": "crossslot", "resolution": 6, "arm_length": 1.0, "u_mean": 0.02,
                  "tau": 0.8},
         "transport": {"diffusivity": 0.02}}
    case = case_from_dict(d)
    flow, tp = (create(r, case) for r in case.roles)
    init = tp.initialize

    def poisoned(context, inputs):
        out = init(context, inputs)
        tp.solver._src[5][8, 3, 6] = np.nan
        return out

    tp.initialize = poisoned
    with pytest.raises(ParticipantFailed) as info:
        run_inprocess([flow, tp], 150)
    text = str(info.value)
    assert info.value.role == "transport", text
    assert "InstabilityError: numerical instability: transport concentration at step 100" in text
    assert "non-finite population g_" in text
