"""The transport window (transport_lbm.window): the solute computed on a box that follows the cell.

Scene: a permeable sphere (R = 5, empty) carried along x by a uniform flow u = 0.02 through a
channel at c = 1 (inflow face at 1, zero-flux side walls, outflow face), 900 steps. The window
is measured against the whole box: c-bar inside the cell (relative), and the solute outside
the window stays exactly at its equilibrium. Measured (hybrid, D = 0.02, P = 2e-3, 1500 steps):
margin 3 nodes 2.5e-2, 5: 6.6e-3, 8: 1.9e-3, 12: 3.1e-4 (docs/validation/transport_window.md).
"""

import numpy as np
import pytest

from transport_lbm.meshes import octasphere
from transport_lbm.solver import TransportSolver
from transport_lbm.window import follow

N = (48, 20, 20)
C0, R, U = (12.3, 9.6, 9.4), 5.0, 0.02
FACES = {"x-": ("inflow", 1.0), "x+": "outflow", "y-": "zero_flux", "y+": "zero_flux",
         "z-": "zero_flux", "z+": "zero_flux"}


def _solver():
    p, t = octasphere(3, R, C0)
    s = TransportSolver(N, 0.02, collision="hybrid", boundaries=FACES)
    u = np.zeros((3,) + N)
    u[0] = U
    s.set_velocity(u)
    perm = np.full(len(t), 2e-3)
    s.set_membrane(p, t, perm)
    s.set_concentration(np.where(s.flags, 0.0, 1.0))
    return s, p, t, perm


def _advance(s, p, t, perm, margin, k0, k1, win=None):
    c = []
    v = np.tile([U, 0.0, 0.0], (len(p), 1))
    for k in range(k0, k1):
        q = p + np.array([U * k, 0.0, 0.0])
        if k:
            s.set_membrane(q, t, perm, v)
        if margin:
            win = follow(q, margin, N, win)
            s.set_window(win[0], win[1], 1.0)
        s.step(1)
        if k % 100 == 99:
            c.append(s.mean_inside())
    return np.array(c), win


@pytest.fixture(scope="module")
def whole_box():
    s, p, t, perm = _solver()
    return _advance(s, p, t, perm, 0, 0, 900)[0]


@pytest.mark.parametrize("margin, tol", [(3, 4e-2), (8, 4e-3)])
def test_window_follows_the_cell_within_the_measured_error(whole_box, margin, tol):
    s, p, t, perm = _solver()
    c, win = _advance(s, p, t, perm, margin, 0, 900)
    err = np.max(np.abs(c - whole_box)) / whole_box[-1]
    assert err < tol
    assert whole_box[-1] > 0.3  # the cell has taken up solute: the comparison means something
    # outside the window nothing is computed: the concentration there is exactly 1
    conc = s.concentration()
    out = np.ones(N, bool)
    out[win[0][0]:win[1][0], win[0][1]:win[1][1], win[0][2]:win[1][2]] = False
    assert out.any() and np.abs(conc[out] - 1.0).max() < 1e-15
    assert s.window_nodes == int(np.prod(win[1] - win[0]))


def test_error_falls_with_the_margin(whole_box):
    errs = []
    for margin in (3, 5, 8):
        s, p, t, perm = _solver()
        c, _ = _advance(s, p, t, perm, margin, 0, 600)
        errs.append(np.max(np.abs(c - whole_box[:6])) / whole_box[5])
    assert errs[0] > errs[1] > errs[2]


def test_restart_with_a_window_is_bitwise():
    s, p, t, perm = _solver()
    _, win = _advance(s, p, t, perm, 5, 0, 250)
    saved = s.checkpoint_arrays()
    _advance(s, p, t, perm, 5, 250, 400, win)
    want = s.concentration()
    r, _, _, _ = _solver()
    r.load_checkpoint_arrays(saved, t)
    _advance(r, p, t, perm, 5, 250, 400, tuple(r.window[:2]))
    np.testing.assert_array_equal(r.concentration(), want)


def test_window_refused_outside_the_lattice():
    s, p, t, perm = _solver()
    with pytest.raises(Exception, match="transport.window"):
        s.set_window((0, 0, 0), (60, 20, 20), 1.0)
