"""The unrolled D3Q19 AA-pattern bulk kernels, as source generated when first needed.

One kernel per (parity, collision, force mode, tau mode, dtype, velocity output): :func:`_kernel`
writes its source, :func:`module_source` the module that holds it (the imports it needs and the
kernel). :func:`flow_lbm.kernels.bulk_kernel` writes that module into the ignored build area
(``build/generated/`` in a source checkout, :mod:`flow_lbm.kernels._loader`) under a name that
carries the hash of its text and imports it; nothing generated is committed. Each q-plane is a
separate 3-D argument so LLVM can prove the planes do not alias and vectorises the inner z loop.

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


def _kernel(parity, coll, force, tau, dt, uout=False):
    K = lambda x: _lit(x, dt)  # noqa: E731
    name = f"aa_{parity}_{coll}_{force}_{tau}_{dt}" + ("_u" if uout else "")
    args = ", ".join(f"f{q}" for q in range(Q))
    lam = force == "fieldlam"
    if lam and coll != "trt":
        raise ValueError("fieldlam: TRT only")
    extra = (", wc, fmagic, lreg" if lam else "") + (", uo0, uo1, uo2" if uout else "")
    lines = []
    lines.append("@njit(parallel=True, cache=True)")
    lines.append(f"def {name}({args}, mask, fx, fy, fz, taufld, nx, ny, nz, wa, wb, magic, Fx, Fy, Fz, zfill{extra}):")
    doc = (f'    """AA-pattern {parity} step, {coll.upper()}, force={force}, tau={tau}, {dt}'
           + (', with velocity output' if uout else '') + '.\n\n'
           '    Even step: read f_i(x) from slot i at x, collide, write f*_i to slot ibar at x.\n'
           '    Odd step: read f_i(x) from slot ibar at x - c_i, collide, write f*_i to slot i at\n'
           '    x + c_i (Bailey et al., ICPP 2009). Collision: see flow_lbm.collision.bgk / .trt;\n'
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
    lines.append(f"{ind}rho = " + " + ".join(f"p{q}" for q in range(Q)))
    for a, comp in enumerate("xyz"):
        plus = [f"p{q}" for q in range(Q) if C[q][a] == 1]
        minus = [f"p{q}" for q in range(Q) if C[q][a] == -1]
        lines.append(f"{ind}j{comp} = ({' + '.join(plus)}) - ({' + '.join(minus)})")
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
    if force != "none":
        lines.append(f"{ind}ug3 = {K(3.0)} * (ux * gx + uy * gy + uz * gz)")
        lines.append(f"{ind}sp = {K(1.0)} - {K(0.5)} * om")
        if coll == "trt":
            lines.append(f"{ind}sm = {K(1.0)} - {K(0.5)} * omm")
    # rest population
    w0 = K(W[0])
    lines.append(f"{ind}e0 = {w0} * rho * ({K(1.0)} - usq)")
    post = {}
    if force != "none":
        lines.append(f"{ind}r0 = p0 - om * (p0 - e0) - sp * {w0} * ug3")
    else:
        lines.append(f"{ind}r0 = p0 - om * (p0 - e0)")
    post[0] = "r0"
    for (a, b) in PAIRS:
        w = K(W[a])
        cu = _cdot(C[a], ("ux", "uy", "uz"))
        lines.append(f"{ind}cu = {K(3.0)} * {cu}")
        lines.append(f"{ind}ep = {w} * rho * ({K(1.0)} + {K(0.5)} * cu * cu - usq)")
        lines.append(f"{ind}em = {w} * rho * cu")
        if force != "none":
            cg = _cdot(C[a], ("gx", "gy", "gz"))
            lines.append(f"{ind}cg = {K(3.0)} * {cg}")
            lines.append(f"{ind}splus = {w} * (cu * cg - ug3)")
            lines.append(f"{ind}sminus = {w} * cg")
        if coll == "bgk":
            if force != "none":
                lines.append(f"{ind}r{a} = p{a} - om * (p{a} - ep - em) + sp * (splus + sminus)")
                lines.append(f"{ind}r{b} = p{b} - om * (p{b} - ep + em) + sp * (splus - sminus)")
            else:
                lines.append(f"{ind}r{a} = p{a} - om * (p{a} - ep - em)")
                lines.append(f"{ind}r{b} = p{b} - om * (p{b} - ep + em)")
        else:
            lines.append(f"{ind}dp = om * ({K(0.5)} * (p{a} + p{b}) - ep)")
            lines.append(f"{ind}dm = omm * ({K(0.5)} * (p{a} - p{b}) - em)")
            if force != "none":
                lines.append(f"{ind}dp = dp - sp * splus")
                lines.append(f"{ind}dm = dm - sm * sminus")
            lines.append(f"{ind}r{a} = p{a} - dp - dm")
            lines.append(f"{ind}r{b} = p{b} - dp + dm")
        post[a], post[b] = f"r{a}", f"r{b}"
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
