"""How long the Re 80 cross-slot takes to reach the spiral from ``flow.perturbation``.

    .venv/bin/python docs/paper/spiral_spinup.py 20 80 0.1 12000 > docs/paper/spiral_spinup.csv

Arguments: nodes across 2l, Re, the swirl's amplitude A / U, steps. The flow alone (arms 4 l,
the Mach-limit U, TRT, from rest plus the swirl of :meth:`flow_lbm.crossslot.CrossSlot.swirl`)
as on the half-resolution lattice of the 40-across case's spin-up; every 1000 steps the order
parameter ``omega_z W / U`` at the centre (:meth:`~flow_lbm.crossslot.CrossSlot.order_parameter`)
and ``t U / l`` are printed as CSV.
"""

import sys

import numpy as np

from flow_lbm.participant import FlowParticipant, macroscopic_velocity
from flow_lbm.units import lattice_units


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    n, re, amp, total = int(argv[0]), float(argv[1]), float(argv[2]), int(argv[3])
    lu = lattice_units(n, re=re, width=float(n))
    p = FlowParticipant({"scene": "crossslot", "resolution": n, "arm_length": 4.0, "re": re,
                         "tau": lu.tau, "spinup_steps": 0, "check_every": 100,
                         "perturbation": amp, "background": "off"})
    p.solver = s = p._build(1)
    p.mass_target = s.interior_mass()
    u = np.zeros((3,) + s.shape)
    p._perturb()
    steps_per_t = 0.5 * n / lu.u_mean
    print("step,t_U_over_l,omega_z_W_over_U", flush=True)
    for k in range(1000, total + 1, 1000):
        p._step_solver(k - s.time_step)
        macroscopic_velocity(s, u)
        print(f"{k},{k / steps_per_t:.4g},{float(p._cs.order_parameter(u)):.6g}", flush=True)


if __name__ == "__main__":
    main()
