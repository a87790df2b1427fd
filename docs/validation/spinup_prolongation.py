"""Spin-up from rest against grid sequencing (flow_lbm.prolong) for the cross-slot at Re = 40.

    .venv/bin/python docs/validation/spinup_prolongation.py 40     # fine lattice, nodes across

The shipped case's lattice values (Ma = 0.1: U = 0.0275419, arms 4 l, TRT with Lambda = 3/16,
sparse storage, mass levelling every 100 steps as the coupled run does): the flow from rest
sampled at 6, 8, 10 and 12 l/U, then the half-resolution flow after 10 l/U prolonged onto the
fine lattice and relaxed for 0.25 ... 3 l/U, each compared with the 10 l/U flow from rest
(RMS over the fluid of |u - u_ref| / RMS |u_ref|, and max |u - u_ref| / U). Prints JSON.
"""
import json, sys, time
import numpy as np
from flow_lbm.crossslot import crossslot
from flow_lbm.parallel import make_solver
from flow_lbm.prolong import prolong_fields

RE, ARM, MACH = 40.0, 4.0, 0.1
NF = int(sys.argv[1]) if len(sys.argv) > 1 else 40
U = 0.0275419  # the converter's U at Ma = 0.1 (u_max = Ma c_s, square duct peak ratio)

def build(n):
    cs = crossslot(n, ARM, U, 0.5)
    l = 0.5 * n
    nu = 2 * U * l / RE
    tau = 0.5 + 3 * nu
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    s = make_solver(cs.shape, tau, storage="sparse", collision="trt", magic=3/16, solid=cs.solid,
                    boundary_links=cs.links, periodic=(False,)*3, inlets=ins)
    target = s.interior_mass() if s.needs_mass_levelling else None
    return cs, s, target, l / U

def run(s, target, n, every=100):
    while n > 0:
        m = min(n, every - s.time_step % every)
        s.step(m); n -= m
        if target is not None and s.time_step % every == 0:
            s.level_mass(target)

def rel(a, b, fluid):
    d = np.sqrt(((a - b) ** 2).sum(0))[fluid]
    return float(np.sqrt((d ** 2).mean()) / np.sqrt((np.sqrt((b ** 2).sum(0))[fluid] ** 2).mean())), float(d.max() / U)

out = {}
t0 = time.perf_counter()
cs, s, tg, spt = build(NF)
fluid = ~cs.solid
marks = {}
done = 0
for T in (6.0, 8.0, 10.0, 12.0):
    k = int(round(T * spt)) - done
    run(s, tg, k); done += k
    marks[T] = s.velocity().copy()
    print("rest", T, time.perf_counter() - t0, flush=True)
ref = marks[10.0]
out["from_rest"] = {str(T): rel(v, ref, fluid) for T, v in marks.items()}
t_rest = time.perf_counter() - t0
out["rest_s_per_step_fine"] = t_rest / done
# coarse spin-up 10 l/U, prolong, relax
t0 = time.perf_counter()
csc, sc, tgc, sptc = build(NF // 2)
run(sc, tgc, int(round(10.0 * sptc)))
rho_c, u_c = sc.density(), sc.velocity()
t_coarse = time.perf_counter() - t0
rho_f, u_f = prolong_fields(rho_c, u_c, csc.solid, cs.shape, 2)
cs2, s2, tg2, _ = build(NF)
s2.initialize(rho_f, u_f)
# tg2: the mass of the fluid at rest, as the from-rest spin-up keeps it
out["prolonged_0"] = rel(s2.velocity(), ref, fluid)
done = 0
res = {}
t1 = time.perf_counter()
for T in (0.25, 0.5, 1.0, 1.5, 2.0, 3.0):
    k = int(round(T * spt)) - done
    run(s2, tg2, k); done += k
    res[str(T)] = rel(s2.velocity(), ref, fluid)
    print("prolonged", T, res[str(T)], flush=True)
out["prolonged"] = res
out["coarse_s"] = t_coarse
out["relax_s_per_step"] = (time.perf_counter() - t1) / done
out["nf"] = NF
print(json.dumps(out, indent=1))
