"""Grid sequencing of the cross-slot spin-up (flow.spinup_coarse, flow_lbm.prolong): the spin-up
on the half-resolution lattice, prolonged and relaxed, reaches the flow of the spin-up from rest."""

import numpy as np
import pytest

from flow_lbm.participant import FlowParticipant
from runtime.errors import CaseError


def _section(**kw):
    return {"scene": "crossslot", "resolution": 16, "arm_length": 1.0, "u_mean": 0.02,
            "tau": 1.1, "spinup_steps": 3000, "check_every": 100, "background": "off", **kw}


def _spun(**kw):
    p = FlowParticipant(_section(**kw))
    p.solver = s = p._build(1)
    p.mass_target = s.interior_mass() if p._levels_mass(s) else None
    p.background = p._spin_up()
    u = s.velocity()
    return p, u


def _rms(a, b, fluid):
    d = np.sqrt(((a - b) ** 2).sum(0))[fluid]
    n = np.sqrt((b ** 2).sum(0))[fluid]
    return float(np.sqrt((d ** 2).mean() / (n ** 2).mean()))


def test_coarse_spinup_reaches_the_flow_from_rest():
    """16 across (Re = 1.6, 2.3 viscous times W^2/nu from rest): the coarse 8-across spin-up
    prolonged is within 10 % (RMS over the fluid) of the flow from rest, and 400 steps of
    relaxation here bring it within 0.1 % (measured: 5.0e-2 prolonged, then 1.0e-2, 3.7e-4,
    5.5e-5 and 4.4e-6 after 50, 200, 400 and 800 steps)."""
    ref, u_ref = _spun()
    fluid = ~ref.solver.solid
    direct, u_direct = _spun(spinup_coarse=1)
    relaxed, u_relaxed = _spun(spinup_coarse=400)
    e_direct, e_relaxed = _rms(u_direct, u_ref, fluid), _rms(u_relaxed, u_ref, fluid)
    assert e_direct < 0.1
    assert e_relaxed < 1e-3 and e_relaxed < e_direct / 100
    assert relaxed.solver.time_step == 400  # the fine lattice's steps: the relaxation only
    assert relaxed.background_key() != ref.background_key()


@pytest.mark.parametrize("kw, match", [
    ({"resolution": 15}, "even resolution"),
    ({"wall_offset": 0.3}, "halfway walls"),
    ({"arm_length": 0.6}, "layers halve"),
])
def test_coarse_spinup_refused_where_the_lattice_does_not_halve(kw, match):
    with pytest.raises(CaseError, match=r"^flow\.spinup_coarse: .*" + match):
        FlowParticipant(_section(spinup_coarse=100, **kw))


@pytest.mark.parametrize("storage", ["dense", "sparse"])
def test_spinup_on_more_threads_is_the_same_bits_and_gives_the_threads_back(storage):
    """flow.spinup_threads: the flow-only spin-up on two numba threads (the launcher's default
    when the run has two cores) gives the populations of the spin-up on one, bit for bit,
    from rest and grid-sequenced, and the coupled steps get the solver's own count back."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    for coarse in (0, 200):
        pops = []
        for n in (1, 2):
            p = FlowParticipant(_section(spinup_steps=1200, spinup_coarse=coarse,
                                         storage=storage, spinup_threads=n))
            p.solver = s = p._build(1)
            p.mass_target = s.interior_mass() if p._levels_mass(s) else None
            p._spin_up()
            assert s.threads == 1
            pops.append(s.state_arrays()["populations"].copy())
        np.testing.assert_array_equal(pops[0], pops[1])


def test_spinup_threads_must_be_positive():
    with pytest.raises(CaseError, match=r"^flow\.spinup_threads: must be >= 1"):
        FlowParticipant(_section(spinup_threads=0))
