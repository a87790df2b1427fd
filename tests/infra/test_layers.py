"""The packages' layers and the imports made inside functions (docs/ARCHITECTURE.md, "Layers").

Every module is parsed with :mod:`ast` (nothing is imported), and every ``import`` statement,
at module level or in a function, counts:

* ``runtime`` imports no solver package and no ``coupler`` module;
* no module of a solver package (``flow_lbm``, ``membrane_fem``, ``transport_lbm``) other than
  its ``participant.py`` imports ``coupler``, and none of them imports another solver package;
  the solver cores are named in :data:`CORES`, so that a renamed core is noticed;
* an import inside a function is allowed only where :data:`ALLOWED` gives its reason (a
  measured import-time cost, MPI initialisation, an optional dependency); a new one fails until
  it is hoisted to the module's head or given its reason here, and an entry whose import has
  gone fails until it is removed.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOLVERS = ("flow_lbm", "membrane_fem", "transport_lbm")
PACKAGES = ("runtime", *SOLVERS, "coupler")

CORES = (
    "flow_lbm.solver", "flow_lbm.sparse", "flow_lbm.parallel", "flow_lbm.lattice",
    "flow_lbm.geometry", "flow_lbm.boundaries", "flow_lbm.collision", "flow_lbm.kernels",
    "flow_lbm.sparse_kernels", "flow_lbm.ib", "flow_lbm.units",
    "membrane_fem.solver", "membrane_fem.mesh", "membrane_fem.laws", "membrane_fem.elastic_numba",
    "membrane_fem.elastic_skfem", "membrane_fem.bending", "membrane_fem.viscosity",
    "membrane_fem.damage", "membrane_fem.reference", "membrane_fem.diagnostics",
    "transport_lbm.solver", "transport_lbm.lattice", "transport_lbm.collision",
    "transport_lbm.boundaries", "transport_lbm.walls", "transport_lbm.membrane_bc",
    "transport_lbm.fields", "transport_lbm.storage",
)
"""The solver cores: the numerics below the participants (a name is a module or a package)."""

# the reasons, with the import times measured (python -c "import time; ..." on the 2-core
# development machine, best of 5, numpy already imported where it is anyway)
MPI = "mpi4py initialises MPI on import (0.1 s), not wanted in a serial run"
PLOT = "matplotlib is an optional dependency (extra 'plot'), pyplot 0.7 s"
NUMBA_ENV = ("numba (0.3 s) would read its settings before configure_numba_cache, which "
             "every package's __init__ runs, sets NUMBA_CACHE_DIR")
MESHIO = "meshio (0.11 s) is needed only to read a mesh file"
SKFEM = "scikit-fem (0.5 s) only for the 'skfem' backend, never on the per-step path"
GENERATOR = ("the kernel generator is imported when a variant is first generated, so that "
             "python -m ..._generate does not find itself imported")
CLI = {
    "coupler": "the command line parses its arguments first: coupler.launch takes 1.2 s to "
               "import, coupler.participant 0.3 s, and --help imports only 0.01 s",
    "flow_lbm": "the command line parses its arguments first: the case and output modules take "
                "0.5 s to import, the solvers 0.65 s more, and --help imports only 0.05 s",
    "membrane_fem": "the command line parses its arguments first: the case's modules take 0.5 s "
                    "to import, the scenes' scikit-fem 0.5 s more, and --help imports only 0.3 s",
    "transport_lbm": "the command line parses its arguments first: the case's modules load numba "
                     "(1.1 s), and --help imports only 0.02 s",
}

ALLOWED: dict[tuple[str, str, str], str] = {
    **{("coupler.__main__", "main", m): CLI["coupler"]
       for m in ("coupler.config", "coupler.contract", "coupler.groups", "coupler.launch",
                 "coupler.participant", "coupler.sweep")},
    ("coupler.launch", "_watch_launcher", "coupler.transports.mpi"): MPI,
    ("coupler.launch", "worker_main", "coupler.transports.mpi"): MPI,
    ("coupler.launch", "worker_main", "mpi4py"): MPI,
    ("coupler.launch", "plot_diagnostics", "matplotlib"): PLOT,
    ("coupler.launch", "plot_diagnostics", "matplotlib.pyplot"): PLOT,
    ("coupler.sweep", "plot_results", "matplotlib"): PLOT,
    ("coupler.sweep", "plot_results", "matplotlib.pyplot"): PLOT,
    **{("flow_lbm.__main__", "main", m): CLI["flow_lbm"]
       for m in ("flow_lbm.config", "flow_lbm.parallel", "flow_lbm.scenes", "runtime.output")},
    ("flow_lbm.kernels", "bulk_kernel", "flow_lbm.kernels._generate"): GENERATOR,
    ("flow_lbm.sparse_kernels", "sparse_bulk_kernel", "flow_lbm.sparse_kernels._generate"):
        GENERATOR,
    ("flow_lbm.parallel", "world", "mpi4py"): MPI,
    ("flow_lbm.parallel", "DistributedFlowSolver._allgather_x", "mpi4py"): MPI,
    ("flow_lbm.parallel", "DistributedFlowSolver._finish", "mpi4py"): MPI,
    ("flow_lbm.parallel", "DistributedFlowSolver._setup_sparse_exchange", "mpi4py"): MPI,
    ("flow_lbm.parallel", "DistributedFlowSolver.mass", "mpi4py"): MPI,
    **{("membrane_fem.__main__", "main", m): CLI["membrane_fem"]
       for m in ("membrane_fem.config", "membrane_fem.solver", "runtime.caseio",
                 "runtime.output")},
    **{("membrane_fem.__main__", "run_case", m): CLI["membrane_fem"]
       for m in ("membrane_fem.scenes", "membrane_fem.solver", "runtime.output")},
    ("membrane_fem.mesh", "read_mesh", "meshio"): MESHIO,
    ("membrane_fem.solver", "Membrane.__init__", "membrane_fem.elastic_skfem"): SKFEM,
    ("runtime.numba_env", "numba_threads", "numba"): NUMBA_ENV,
    **{("transport_lbm.__main__", "main", m): CLI["transport_lbm"]
       for m in ("runtime.output", "transport_lbm.config", "transport_lbm.scenes")},
}
"""``(module, function, imported module) -> reason`` for each import inside a function
(``function`` dotted through classes and enclosing functions)."""


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            yield ".".join(parts), path


MODULES = dict(_modules())


def _target(module: str, path: Path, node) -> str:
    """The absolute name of the module an import statement imports."""
    if isinstance(node, ast.Import):
        return node.names[0].name
    if not node.level:
        return node.module
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[:len(package) - node.level + 1]
    # ``from . import x``: the submodule x
    return ".".join(base + [node.module or node.names[0].name])


def _imports(module: str, path: Path):
    """``(function, imported module, line)`` of every import statement; function "" at module
    level (in an ``if``/``try`` there too), else the enclosing functions' dotted names."""
    out = []

    def walk(node, scope, in_function):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                walk(child, scope + [getattr(child, "name", "<lambda>")], True)
            elif isinstance(child, ast.ClassDef):
                walk(child, scope + [child.name], in_function)
            elif isinstance(child, (ast.Import, ast.ImportFrom)):
                names = ([a.name for a in child.names] if isinstance(child, ast.Import)
                         else [_target(module, path, child)])
                for name in names:
                    out.append((".".join(scope) if in_function else "", name, child.lineno))
            else:
                walk(child, scope, in_function)

    walk(ast.parse(path.read_text(), str(path)), [], False)
    return out


IMPORTS = {m: _imports(m, p) for m, p in MODULES.items()}


def _top(name: str) -> str:
    return name.split(".")[0]


def _violations(rule):
    return [f"{MODULES[m].relative_to(ROOT)}:{line} imports {name}"
            for m, found in IMPORTS.items() for _, name, line in found if rule(m, name)]


def test_every_package_is_found():
    for pkg in PACKAGES:
        assert pkg in MODULES, pkg
    missing = [c for c in CORES if c not in MODULES]
    assert not missing, f"solver cores not found (renamed? update CORES): {missing}"


def test_runtime_imports_no_solver_and_no_coupler():
    bad = _violations(lambda m, name: _top(m) == "runtime"
                      and _top(name) in (*SOLVERS, "coupler"))
    assert not bad, "runtime is the bottom layer:\n" + "\n".join(bad)


def test_solver_cores_import_no_coupler():
    bad = _violations(lambda m, name: (m in CORES or any(m.startswith(c + ".") for c in CORES))
                      and _top(name) == "coupler")
    assert not bad, "a solver core imports the coupler:\n" + "\n".join(bad)


def test_only_participants_import_coupler():
    bad = _violations(lambda m, name: _top(m) in SOLVERS and not m.endswith(".participant")
                      and _top(name) == "coupler")
    assert not bad, "only <solver>/participant.py may import coupler:\n" + "\n".join(bad)


def test_solver_packages_import_no_other_solver():
    bad = _violations(lambda m, name: _top(m) in SOLVERS and not m.endswith(".participant")
                      and _top(name) in SOLVERS and _top(name) != _top(m))
    assert not bad, "a solver module imports another solver package:\n" + "\n".join(bad)


def _lazy():
    return {(m, fn, name): line for m, found in IMPORTS.items()
            for fn, name, line in found if fn}


def test_function_level_imports_are_allowed():
    new = [f"{MODULES[m].relative_to(ROOT)}:{line} in {fn}(): import {name}"
           for (m, fn, name), line in sorted(_lazy().items()) if (m, fn, name) not in ALLOWED]
    assert not new, ("imports inside functions without a reason: move them to the module's "
                     "head, or give the measured reason in ALLOWED:\n" + "\n".join(new))


def test_allowed_entries_are_used():
    lazy = _lazy()
    stale = [f"{k}: {why}" for k, why in ALLOWED.items() if k not in lazy]
    assert not stale, "ALLOWED entries whose import is gone (remove them):\n" + "\n".join(stale)
