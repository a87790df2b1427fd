"""The unrolled D3Q19 AA-pattern bulk kernels, as source generated when first needed.

One kernel per (parity, collision, force mode, tau mode, dtype, velocity output): :func:`_kernel`
writes its source, :func:`module_source` the module that holds it (the imports it needs and the
kernel). :func:`flow_lbm.kernels.bulk_kernel` writes that module into the ignored build area
(``build/generated/`` in a source checkout, :mod:`flow_lbm.kernels._loader`) under a name that
carries the hash of its text and imports it; nothing generated is committed. Each q-plane is a
separate 3-D argument so LLVM can prove the planes do not alias and vectorises the inner z loop.

Arithmetic: the pair form. With s_a = f_a + f_abar and d_a = f_a - f_abar for the nine pairs
(a, abar) (the velocities c_a taken once), rho = f_0 + sum_a s_a (a balanced tree of sums, so
the moments do not serialise the loop body) and j = sum_a c_a d_a. The TRT collision with Guo
forcing of :mod:`flow_lbm.collision.trt` (BGK: omega- = omega+) is, per pair, with the
lattice-weight class w of the pair, cu = c_a . u and cg = c_a . g (D3Q19, c_s^2 = 1/3):

    dp = (omega+/2) s_a - A_w - B_w cu^2 - P_w cu cg,      dm = (omega-/2) d_a - C_w cu - M_w cg,
    f*_a = f_a - dp - dm,      f*_abar = f_abar - dp + dm,

    A_w = omega+ w rho (1 - 3 u^2/2) - (1 - omega+/2) w 3 u.g,   B_w = 9/2 omega+ w rho,
    C_w = 3 omega- w rho,   P_w = 9 (1 - omega+/2) w,   M_w = 3 (1 - omega-/2) w,

i.e. dp = omega+ (f+_a - feq+_a) - (1 - omega+/2) S+_a and dm = omega- (f-_a - feq-_a) -
(1 - omega-/2) S-_a with feq+ = w rho (1 + 9/2 cu^2 - 3/2 u^2), feq- = 3 w rho cu, S+ = w (9 cu
cg - 3 u.g), S- = 3 w cg: the same collision with the constants of each weight class computed
once per node (about half the operations of the f+/f- form; the result agrees with
:func:`flow_lbm.kernels.reference` to round-off, tests/flow/test_kernels.py).

The TRT force mode ``"fieldlam"`` (a force field whose nodes relax their odd part with a
second magic parameter, :class:`flow_lbm.solver.FlowSolver` ``force_magic``) has three more
arguments (``wc, fmagic, lreg``, see the kernel docstring).

``python -m flow_lbm.kernels._generate`` writes every variant into the build area and prints
where; ``python -m flow_lbm.kernels._generate even trt fieldlam scalar f64 [u]`` prints the
module of one variant (``u``: with velocity output) for reading.
"""

from __future__ import annotations

import sys

from ..lattice import D3Q19
from ._loader import generated_dir, module_path, write_module

L = D3Q19
Q = L.q
C = L.c.tolist()
OPP = L.opposite.tolist()
W = [str(x) for x in L.weights]
PAIRS = [(i, OPP[i]) for i in range(1, Q) if i < OPP[i]]

FORCE_MODES = ("none", "uniform", "field")
LAM_FORCE_MODES = ("fieldlam",)  # TRT only
TAU_MODES = ("scalar", "field")
COLLS = ("bgk", "trt")
DTYPES = ("f64", "f32")


def _lit(x, dt):
    x = f"({x})" if "/" in str(x) else str(x)
    return f"np.float32({x})" if dt == "f32" else f"float({x})"


def _cdot(c, v):
    terms = []
    for a, s in zip(c, v):
        if a == 1:
            terms.append(f"+{s}")
        elif a == -1:
            terms.append(f"-{s}")
    return "(" + " ".join(terms) + ")" if terms else "0.0"


def _tree(terms):
    """The sum of ``terms`` as a balanced tree of additions: depth log2(n) instead of n - 1,
    so the moments' latency does not serialise the loop body."""
    if len(terms) == 1:
        return terms[0]
    h = (len(terms) + 1) // 2
    return f"({_tree(terms[:h])} + {_tree(terms[h:])})"


def _kernel(parity, coll, force, tau, dt, uout=False):
    K = lambda x: _lit(x, dt)  # noqa: E731
    name = f"aa_{parity}_{coll}_{force}_{tau}_{dt}" + ("_u" if uout else "")
    args = ", ".join(f"f{q}" for q in range(Q))
    lam = force == "fieldlam"
    if lam and coll != "trt":
        raise ValueError("fieldlam: TRT only")
    extra = (", wc, fmagic, lreg" if lam else "") + (", uo0, uo1, uo2" if uout else "")
    lines = []
    lines.append("@njit(parallel=True, cache=True, nogil=True)")
    lines.append(f"def {name}({args}, mask, fx, fy, fz, taufld, nx, ny, nz, wa, wb, magic, Fx, Fy, Fz, zfill{extra}):")
    doc = (f'    """AA-pattern {parity} step, {coll.upper()}, force={force}, tau={tau}, {dt}'
           + (', with velocity output' if uout else '') + '.\n\n'
           '    Even step: read f_i(x) from slot i at x, collide, write f*_i to slot ibar at x.\n'
           '    Odd step: read f_i(x) from slot ibar at x - c_i, collide, write f*_i to slot i at\n'
           '    x + c_i (Bailey et al., ICPP 2009). Collision: flow_lbm.collision.bgk / .trt in the\n'
           '    pair form of flow_lbm/kernels/_generate.py (per pair a, abar: dp, dm from\n'
           '    s = f_a + f_abar, d = f_a - f_abar and per-weight constants A, B, C, P, M);\n'
           '    Guo forcing with u = (sum f c + F/2)/rho. Planes are padded by one ghost layer;\n'
           '    interior nodes are 1..n along each axis. mask (unpadded uint8) switches the force\n'
           '    off in solid nodes. zfill (even step only): also fill the periodic z ghosts of\n'
           '    each row right after it is computed (row-local, still in cache), for the slots\n'
           '    the odd step pulls from them.'
           + ('\n\n    Velocity output: uo0, uo1, uo2 (unpadded) receive the u of the collision,\n'
              '    i.e. the Guo velocity of the state at the start of this step with this step\'s\n'
              '    force, and 0 at solid nodes (mask 0), as FlowSolver.velocity() would report it\n'
              '    before the step (inlet/outlet faces aside).' if uout else '')
           + ('\n\n    fieldlam: a node with lreg (unpadded uint8) not 0 relaxes its odd part with\n'
              '    omega- = wc (tau scalar) or from fmagic (tau field), every other node with wb /\n'
              '    magic: an immersed membrane gets its Lambda (flow_lbm.ib.sheet_magic) in a region\n'
              '    around it while the walls keep theirs (FlowSolver force_magic).' if lam else '')
           + '"""')
    lines.append(doc)
    lines.append("    for i in prange(1, nx + 1):")
    lines.append("        for j in range(1, ny + 1):")
    lines.append("            for k in range(1, nz + 1):")
    ind = " " * 16
    for q in range(Q):
        cx, cy, cz = C[q]
        if parity == "even":
            lines.append(f"{ind}p{q} = f{q}[i, j, k]")
        else:
            lines.append(f"{ind}p{q} = f{OPP[q]}[i - ({cx}), j - ({cy}), k - ({cz})]")
    for (a, b) in PAIRS:
        lines.append(f"{ind}s{a} = p{a} + p{b}")
        lines.append(f"{ind}d{a} = p{a} - p{b}")
    lines.append(f"{ind}rho = " + _tree(["p0"] + [f"s{a}" for a, _ in PAIRS]))
    for a, comp in enumerate("xyz"):
        plus = [f"d{p}" for p, _ in PAIRS if C[p][a] == 1]
        minus = [f"d{p}" for p, _ in PAIRS if C[p][a] == -1]
        lines.append(f"{ind}j{comp} = {_tree(plus)}" + (f" - {_tree(minus)}" if minus else ""))
    if force != "none":
        lines.append(f"{ind}m = {K(1.0)} if mask[i - 1, j - 1, k - 1] else {K(0.0)}")
        if force == "uniform":
            for comp in "xyz":
                lines.append(f"{ind}g{comp} = F{comp} * m")
        else:
            for comp in "xyz":
                lines.append(f"{ind}g{comp} = (F{comp} + f{comp}[i - 1, j - 1, k - 1]) * m")
    lines.append(f"{ind}ir = {K(1.0)} / rho")
    for comp in "xyz":
        if force != "none":
            lines.append(f"{ind}u{comp} = (j{comp} + {K(0.5)} * g{comp}) * ir")
        else:
            lines.append(f"{ind}u{comp} = j{comp} * ir")
    if uout:
        mo = "m" if force != "none" else "mo"
        if force == "none":
            lines.append(f"{ind}mo = {K(1.0)} if mask[i - 1, j - 1, k - 1] else {K(0.0)}")
        for q, comp in enumerate("xyz"):
            lines.append(f"{ind}uo{q}[i - 1, j - 1, k - 1] = u{comp} * {mo}")
    lines.append(f"{ind}usq = {K(1.5)} * (ux * ux + uy * uy + uz * uz)")
    if tau == "scalar":
        lines.append(f"{ind}om = wa")
        if lam:
            lines.append(f"{ind}omm = wc if lreg[i - 1, j - 1, k - 1] else wb")
        elif coll == "trt":
            lines.append(f"{ind}omm = wb")
    else:
        lines.append(f"{ind}tp = taufld[i - 1, j - 1, k - 1]")
        lines.append(f"{ind}om = {K(1.0)} / tp")
        if lam:
            lines.append(f"{ind}mg = fmagic if lreg[i - 1, j - 1, k - 1] else magic")
            lines.append(f"{ind}omm = {K(1.0)} / ({K(0.5)} + mg / (tp - {K(0.5)}))")
        elif coll == "trt":
            lines.append(f"{ind}omm = {K(1.0)} / ({K(0.5)} + magic / (tp - {K(0.5)}))")
    if coll == "bgk":
        lines.append(f"{ind}omm = om")
    if force != "none":
        lines.append(f"{ind}ug3 = {K(3.0)} * (ux * gx + uy * gy + uz * gz)")
        lines.append(f"{ind}sp = {K(1.0)} - {K(0.5)} * om")
        lines.append(f"{ind}sm = {K(1.0)} - {K(0.5)} * omm" if coll == "trt" else f"{ind}sm = sp")
    # the pair form of the collision (module docstring)
    lines.append(f"{ind}q1 = {K(1.0)} - usq")
    lines.append(f"{ind}hom = {K(0.5)} * om")
    lines.append(f"{ind}homm = {K(0.5)} * omm")
    w0 = K(W[0])
    if force != "none":
        lines.append(f"{ind}r0 = p0 - om * (p0 - {w0} * rho * q1) - sp * {w0} * ug3")
    else:
        lines.append(f"{ind}r0 = p0 - om * (p0 - {w0} * rho * q1)")
    classes = {}
    for (a, b) in PAIRS:
        classes.setdefault(W[a], len(classes))
    for w, c in classes.items():
        lines.append(f"{ind}wr{c} = {K(w)} * rho")
        lines.append(f"{ind}A{c} = om * wr{c} * q1")
        if force != "none":
            lines.append(f"{ind}A{c} = A{c} - sp * {K(w)} * ug3")
            lines.append(f"{ind}P{c} = {K(9.0)} * sp * {K(w)}")
            lines.append(f"{ind}M{c} = {K(3.0)} * sm * {K(w)}")
        lines.append(f"{ind}B{c} = {K(4.5)} * om * wr{c}")
        lines.append(f"{ind}C{c} = {K(3.0)} * omm * wr{c}")
    for (a, b) in PAIRS:
        c = classes[W[a]]
        lines.append(f"{ind}cu = {_cdot(C[a], ('ux', 'uy', 'uz'))}")
        if force != "none":
            lines.append(f"{ind}cg = {_cdot(C[a], ('gx', 'gy', 'gz'))}")
            lines.append(f"{ind}dp = hom * s{a} - A{c} - B{c} * cu * cu - P{c} * cu * cg")
            lines.append(f"{ind}dm = homm * d{a} - C{c} * cu - M{c} * cg")
        else:
            lines.append(f"{ind}dp = hom * s{a} - A{c} - B{c} * cu * cu")
            lines.append(f"{ind}dm = homm * d{a} - C{c} * cu")
        lines.append(f"{ind}r{a} = p{a} - dp - dm")
        lines.append(f"{ind}r{b} = p{b} - dp + dm")
    for q in range(Q):
        cx, cy, cz = C[q]
        if parity == "even":
            lines.append(f"{ind}f{OPP[q]}[i, j, k] = r{q}")
        else:
            lines.append(f"{ind}f{q}[i + ({cx}), j + ({cy}), k + ({cz})] = r{q}")
    if parity == "even":
        lines.append("            if zfill:")
        for q in range(Q):
            if C[q][2] == 1:
                lines.append(f"                f{q}[i, j, nz + 1] = f{q}[i, j, 1]")
            elif C[q][2] == -1:
                lines.append(f"                f{q}[i, j, 0] = f{q}[i, j, nz]")
    return name, "\n".join(lines) + "\n"


GROUP = "flow_lbm/kernels"
"""Sub-folder of the build area the dense kernel modules go to."""

HEADER = ('"""GENERATED from flow_lbm/kernels/_generate.py when first needed -- do not edit.\n\n'
          'D3Q19 AA-pattern bulk kernel (see the generator for the scheme)."""\n\n'
          "import numpy as np\n"
          "from numba import njit, prange\n\n\n")


def variants():
    """Every key ``(parity, collision, force, tau, dtype, velocity)`` the generator knows."""
    keys = []
    for parity in ("even", "odd"):
        for coll in COLLS:
            for force in FORCE_MODES + (LAM_FORCE_MODES if coll == "trt" else ()):
                for tau in TAU_MODES:
                    for dt in DTYPES:
                        for uout in (False, True):
                            keys.append((parity, coll, force, tau, dt, uout))
    return tuple(keys)


def module_source(parity, coll, force, tau, dt, uout=False):
    """``(name, text)``: the kernel's name and the source of the module that holds it."""
    name, src = _kernel(parity, coll, force, tau, dt, uout)
    return name, HEADER + src


def _main(argv):
    if argv:
        key = list(argv)
        uout = key[-1] == "u"
        if uout:
            key = key[:-1]
        if len(key) != 5:
            raise SystemExit("usage: python -m flow_lbm.kernels._generate "
                             "[even|odd bgk|trt none|uniform|field|fieldlam scalar|field f64|f32 [u]]")
        print(module_source(*key, uout)[1], end="")
        return
    written = 0
    for key in variants():
        name, text = module_source(*key)
        written += write_module(module_path(GROUP, name, text), text)
    print(f"{len(variants())} kernel modules in {generated_dir() / GROUP} ({written} written)")


if __name__ == "__main__":
    _main(sys.argv[1:])
