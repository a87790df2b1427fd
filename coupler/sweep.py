"""Parameter sweeps: one command runs a case over the cartesian product of key values.

::

    cellflow sweep cases/paper/re40.toml --set case.ca=0.1,0.2,0.4 --set case.eta=0,10 \\
        --set case.nodes_across=40 --out runs/sweep-ca-eta [--jobs N] [--restart]

or a sweep file (``cellflow sweep sweep.toml --out DIR``)::

    [sweep]
    base = "../cases/paper/re40.toml"     # relative to the sweep file
    jobs = 0                              # 0: cores // cores per run
    outputs = ["membrane.D_xz:max", "transport.c_inside"]   # default: all
    [sweep.vary]
    "case.ca" = [0.1, 0.2, 0.4]
    "case.eta" = [0, 10]

Keys that must change together (a Reynolds number with the viscosity ratio and the Peclet
number that go with it) go in ``[sweep.together]`` (``--together KEY=V1,V2,...``): lists of
one length, read point by point, that form one axis of the product, before the others::

    [sweep.together]
    "case.re" = [0.4, 40]
    "case.lambda_mu" = [0.5, 5]

Every key is dotted from the case file's top (``case.ca``, ``flow.tau``,
``membrane.G_s``).  Each point of the product is a folder ``DIR/<name>`` named from
its values (``ca=0.1_eta=10``) holding ``case.toml`` (the base with the point's values),
``log.txt`` (what its runs printed), ``point.json`` (each run of it: what, when, how it
ended) and ``run/``, a normal run folder of ``cellflow run``.

Before any point runs, every point's case is built and validated (the case file, then
each participant's adapter and the interface contract, as :func:`coupler.launch.run_case`
does), so a bad key or value refuses the whole sweep with the key named.  An existing
sweep folder needs ``--restart``: a point whose run completed is skipped; one with
checkpoints (interrupted, or completed with fewer ``coupling.steps``) is continued with
``cellflow run --restart``; one without usable checkpoints is run again from step 0; a
failed one is reported and left unless ``--retry-failed``.  A point whose recorded case
differs from its case now (other than ``coupling.steps``) is refused, naming the key.

Points run side by side, each a subprocess ``cellflow run``, up to ``--jobs`` at a time
(default ``cores // cores per run``, cores per run = ``coupling.cores``, else the sum
of ``coupling.threads``, else one per participant).  Each job is pinned to its own slice
of the cores (CPU affinity, inherited by its participants, whose automatic thread counts
then share that slice): the case files, and so the runs' records and ``--restart``, do
not depend on ``--jobs``.  SIGINT or SIGTERM to the sweep stops its running points (they
stop at one agreed step and checkpoint when their case checkpoints) and the sweep exits
with 128 + the signal; a point's run also gets SIGTERM if the sweep dies however.

``DIR/results.csv`` (rewritten as each point ends) has one row per point: the varied
keys, ``point``, ``status``, ``wall_s`` (all its runs), ``steps``, and the outputs;
``DIR/plots/<output>.png`` (at the end, and after a stop) plots each output against the
first varied key, one curve per combination of the other keys.  Outputs (``--outputs``):

- ``NAME``: the final value of the diagnostic ``NAME`` (``summary["final"]``);
- ``NAME:max`` / ``NAME:min`` / ``NAME:mean``: over the time series in ``run.h5``;
- ``summary.KEY``: a scalar of ``summary.json`` (``summary.membrane.d_max``).

Default: every diagnostic's final value and maximum, and the participants' scalar
summaries.
"""

from __future__ import annotations

import csv
import ctypes
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coupler.config import case_from_dict
from coupler.contract import check_declarations
from coupler.launch import _checkpoint_step, mpiexec
from coupler.registry import create
from coupler.restart import case_change, check_restart
from runtime.caseio import load_toml
from runtime.errors import CaseError
from runtime.output import _write_atomically, read_diagnostics

__all__ = ["Point", "Sweep", "parse_values", "dump_toml", "point_name", "plan_sweep",
           "run_sweep", "sweep_main", "point_state", "read_outputs", "write_results"]

STOP_WAIT_S = 120.0
"""How long a stopped sweep waits for its points to checkpoint and exit before SIGKILL."""

EXIT_WAIT_S = 5.0
"""A stopped point whose launcher wrote its summary but has not exited this long after is
ended with SIGKILL (its outputs and summary are complete by then)."""

POLL_S = 0.05
REDUCTIONS = ("max", "min", "mean", "final")
SKIP_SERIES = ("step", "time")


def parse_values(text: str, key: str = "--set") -> list:
    """Values of ``--set KEY=V1,V2,...``: TOML values (numbers, booleans, quoted
    strings, arrays), a bare word taken as a string."""
    try:
        values = tomllib.loads(f"v = [{text}]")["v"]
    except tomllib.TOMLDecodeError:
        values = []
        for part in text.split(","):
            part = part.strip()
            try:
                values.append(tomllib.loads(f"v = {part}")["v"])
            except tomllib.TOMLDecodeError:
                values.append(part)
    if not values or any(v == "" for v in values):
        raise CaseError(f"{key}: no values in {text!r} (give KEY=V1,V2,...)")
    return values


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _toml_value(v, key: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, key) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x, key)}"
                               for k, x in v.items()) + "}"
    raise CaseError(f"{key}: cannot write {type(v).__name__} {v!r} as TOML")


def dump_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested dictionaries (sub-tables as ``[a.b]``) of scalars and arrays."""
    lines = [f"{_toml_key(k)} = {_toml_value(v, f'{prefix}.{k}'.lstrip('.'))}"
             for k, v in data.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            text += f"\n[{name}]\n" + dump_toml(v, name)
    return text


def _set(data: dict, key: str, value) -> None:
    *head, last = key.split(".")
    table = data
    for i, k in enumerate(head):
        table = table.setdefault(k, {})
        if not isinstance(table, dict):
            raise CaseError(f"{key}: {'.'.join(head[:i + 1])} is a value, not a table")
    table[last] = value


def _format(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return ",".join(_format(x) for x in v)
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", str(v)).strip("-") or "-"


def point_name(values: dict) -> str:
    """Folder name of a point: ``last=value`` of each key joined by ``_`` (the whole
    dotted key where two keys end alike)."""
    tails = [k.rsplit(".", 1)[-1] for k in values]
    names = [t if tails.count(t) == 1 else k for t, k in zip(tails, values)]
    return "_".join(f"{n}={_format(v)}" for n, v in zip(names, values.values()))


@dataclass
class Point:
    """One point of a sweep.

    Attributes
    ----------
    name : str
        Its folder name.
    values : dict
        ``{dotted key: value}``.
    folder : Path
        ``<sweep>/<name>``.
    data : dict
        Its case file (the base with the values set).
    steps : int
        Its ``coupling.steps``.
    action : str
        What the sweep does with it: ``"run"``, ``"restart"``, ``"rerun"`` (from step 0
        over what is there), ``"skip"`` (completed), ``"failed"`` (left) or ``"later"``
        (not now: ``--max-points``).
    cores : int
        Cores one run of it wants (see the module's description).
    status : str
        ``"pending"``, ``"running"``, ``"completed"``, ``"interrupted"`` or ``"failed"``.
    runs : list of dict
        Its runs so far (``point.json``).
    results : dict or None
        Its outputs, once read from its completed run.
    """

    name: str
    values: dict
    folder: Path
    data: dict
    steps: int = 0
    cores: int = 1
    action: str = "run"
    status: str = "pending"
    runs: list = field(default_factory=list)
    results: dict | None = None

    @property
    def run_dir(self) -> Path:
        return self.folder / "run"

    @property
    def case_file(self) -> Path:
        return self.folder / "case.toml"


@dataclass
class Sweep:
    """A planned sweep: its points (validated) and how they run.

    Attributes
    ----------
    out : Path
        The sweep folder.
    keys : tuple of str
        The varied dotted keys, in order (the ``together`` keys first).
    points : list of Point
        The cartesian product of their values (the last key fastest; the ``together`` keys
        one axis).
    jobs : int
        Points run side by side.
    cores_per_job : int
        Cores each job is pinned to.
    transport : str or None
        ``--transport`` of the points' runs (None: each case's ``coupling.transport``).
    outputs : tuple of str or None
        The table's output columns (None: all, see :func:`read_outputs`).
    plots : bool
        Write ``plots/<output>.png``.
    """

    out: Path
    keys: tuple
    points: list
    jobs: int
    cores_per_job: int
    transport: str | None
    outputs: tuple | None
    plots: bool = True


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def point_state(run_dir: Path, steps: int) -> tuple:
    """``(state, detail)`` of a point's run folder for a case of ``steps`` steps:
    ``"empty"``, ``"completed"``, ``"continue"`` (checkpoints to restart from),
    ``"failed"`` or ``"stale"`` (something there, nothing to continue from)."""
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "empty", None
    summary = _read_json(run_dir / "summary.json") or {}
    roles = summary.get("roles") or list((_read_json(run_dir / "case.resolved.json") or {})
                                         .get("sections", {}))
    ckpt = _checkpoint_step(run_dir, roles) if roles else None
    status = summary.get("status")
    if status == "completed" and summary.get("steps") == steps:
        return "completed", summary
    if status == "failed":
        return "failed", summary.get("error", "")
    if ckpt is not None and ckpt <= steps:
        return "continue", ckpt
    return "stale", status


def _changed_key(case, run_dir: Path) -> str | None:
    """The first case key (other than ``coupling.steps``) in which ``case`` differs from the
    run recorded in ``run_dir``, as ``"key (was .., now ..)"``; None if the same."""
    old = _read_json(run_dir / "case.resolved.json")
    changed = None if old is None else case_change(old, case)
    if changed is None:
        return None
    key, was, now = changed
    return f"{key} (was {was!r}, now {now!r})"


def _cores() -> list:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:
        return list(range(os.cpu_count() or 1))


def _cores_per_run(case) -> int:
    if case.coupling.cores:
        return case.coupling.cores
    explicit = [getattr(case.coupling.threads, r) for r in case.roles]
    if all(explicit):
        return sum(explicit)
    return len(case.roles)


def _axes(vary: dict, together: dict | None) -> list:
    """The product's axes: ``(keys, [values per point])``; the ``together`` keys one axis.

    Raises
    ------
    CaseError
        No key, a key without values, together-lists of unequal length, a key in both.
    """
    together = dict(together or {})
    if not vary and not together:
        raise CaseError("sweep.vary: no key to vary (give --set KEY=V1,V2,...)")
    for key, values in {**together, **vary}.items():
        if not isinstance(values, list) or not values:
            raise CaseError(f"{key}: give a non-empty list of values to sweep")
    axes = []
    if together:
        both = sorted(set(together) & set(vary))
        if both:
            raise CaseError(f"{both[0]}: varied both on its own (sweep.vary, --set) and "
                            "together with other keys (sweep.together)")
        lengths = {k: len(v) for k, v in together.items()}
        first = next(iter(together))
        for key, n in lengths.items():
            if n != lengths[first]:
                raise CaseError(f"{key}: sweep.together lists must have one length: {n} "
                                f"values, {first} has {lengths[first]}")
        axes.append((tuple(together), list(zip(*together.values()))))
    axes += [((k,), [(v,) for v in vals]) for k, vals in vary.items()]
    return axes


def plan_sweep(base, vary: dict, out, *, jobs: int = 0, transport: str | None = None,
               restart: bool = False, retry_failed: bool = False, outputs=None,
               plots: bool = True, together: dict | None = None) -> Sweep:
    """Build and validate every point of a sweep; write nothing.

    Parameters
    ----------
    base : path-like or dict
        The base case file (or its parsed content).
    vary : dict
        ``{dotted key: list of values}``; the points are their cartesian product (the last
        key varies fastest).
    together : dict, optional
        ``{dotted key: list of values}``, lists of one length whose i-th values make one
        value of a single axis of the product (the first, slowest).
    out : path-like
        The sweep folder.
    jobs : int
        Points run side by side; 0: cores // cores per run (at least 1).
    transport, restart, retry_failed, outputs, plots
        See :func:`run_sweep` and the module's description.

    Raises
    ------
    CaseError
        Naming the key: no key to vary, a key without values, ``together`` lists of unequal
        length or a key both there and in ``vary``, a value the case or a participant refuses (with the point's name), an existing sweep folder without
        ``restart``, a point whose recorded case differs, two points with one folder name.
    """
    axes = _axes(vary, together)
    if jobs < 0:
        raise CaseError(f"sweep.jobs: must be >= 0 (0: automatic), got {jobs}")
    _check_outputs(outputs)
    if isinstance(base, dict):
        base_data = base
    else:
        base_data = load_toml(base)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaseError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not restart:
        raise CaseError(f"--out {out}: holds an earlier sweep; continue it with --restart or "
                        "choose another folder")
    kinds = set()
    keys = tuple(k for ks, _ in axes for k in ks)
    points, seen = [], {}
    for combo in itertools.product(*(vals for _, vals in axes)):
        values = dict(zip(keys, (v for group in combo for v in group)))
        name = point_name(values)
        if name in seen:
            raise CaseError(f"{keys[0]}: points {seen[name]} and {values} share the folder "
                            f"name {name!r}")
        seen[name] = values
        data = json.loads(json.dumps(base_data))
        for k, v in values.items():
            _set(data, k, v)
        folder = out / name
        try:
            case = case_from_dict(data, str((folder / "case.toml").resolve()))
            participants = [create(r, case) for r in case.roles]
            check_declarations([p.declare() for p in participants], case.coupling.scheme)
            del participants
        except CaseError as exc:
            raise CaseError(f"{exc} (sweep point {name})") from None
        text = dump_toml(data)
        if tomllib.loads(text) != data:
            raise CaseError(f"{keys[0]}: the case of point {name} does not survive its "
                            "writing as TOML")
        kinds.add(transport or case.coupling.transport.value)
        p = Point(name, values, folder, data, case.coupling.steps)
        state, detail = point_state(p.run_dir, p.steps)
        if state != "empty":
            changed = _changed_key(case, p.run_dir)
            if changed:
                raise CaseError(f"{changed.split(' ', 1)[0]}: point {name} was run with another "
                                f"case: {changed}; use another --out")
        if state == "completed":
            p.action, p.status = "skip", "completed"
        elif state == "failed":
            p.action, p.status = ("rerun" if retry_failed else "failed"), "failed"
            if retry_failed and (_checkpoint_ok(case, p.run_dir)):
                p.action = "restart"
        elif state == "continue":
            try:
                check_restart(case, p.run_dir)
            except CaseError as exc:
                raise CaseError(f"{exc} (sweep point {name})") from None
            p.action, p.status = "restart", "interrupted"
        elif state == "stale":
            p.action, p.status = "rerun", detail or "interrupted"
        points.append(p)
        p.cores = _cores_per_run(case)
    if "mpi" in kinds:
        mpiexec()
    per = max(p.cores for p in points)
    ncores = len(_cores())
    njobs = jobs or max(1, ncores // per)
    return Sweep(out, keys, points, njobs, max(1, ncores // njobs), transport,
                 tuple(outputs) if outputs else None, plots)


def _checkpoint_ok(case, run_dir: Path) -> bool:
    try:
        check_restart(case, run_dir)
        return True
    except CaseError:
        return False


def _now() -> str:
    t = time.time()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t * 1e3) % 1000:03d}Z"


def _child_setup(cores):
    def setup():  # pragma: no cover - runs in the child between fork and exec
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        try:
            os.sched_setaffinity(0, cores)
        except (AttributeError, OSError):
            pass
    return setup


def _command(sweep: Sweep, p: Point) -> list:
    cmd = [sys.executable, "-m", "coupler", "run", str(p.case_file), "--out", str(p.run_dir),
           "--quiet"]
    if sweep.transport:
        cmd += ["--transport", sweep.transport]
    if p.action == "restart":
        cmd.append("--restart")
    elif p.action == "rerun":
        cmd.append("--force")
    return cmd


def _load_point_record(p: Point) -> None:
    rec = _read_json(p.folder / "point.json") or {}
    p.runs = list(rec.get("runs", []))


def _save_point_record(p: Point) -> None:
    _write_atomically(p.folder / "point.json", json.dumps(
        {"name": p.name, "values": p.values, "status": p.status, "runs": p.runs},
        indent=2) + "\n")


class _Stop:
    """SIGINT/SIGTERM to the sweep set :attr:`signum` (the main loop then stops the points)."""

    def __init__(self):
        self.signum = None
        self.old = {}

    def _handle(self, signum, frame):
        self.signum = self.signum or signum

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, handler in self.old.items():
            signal.signal(sig, handler)


def run_sweep(sweep: Sweep, *, echo=print) -> int:
    """Run the points of a planned sweep (:func:`plan_sweep`); write ``results.csv`` and
    the plots; return the exit status: 0 all completed, 1 some failed or not run, 128 +
    signal when stopped by SIGINT/SIGTERM."""
    out = sweep.out
    out.mkdir(parents=True, exist_ok=True)
    for p in sweep.points:
        p.folder.mkdir(exist_ok=True)
        p.case_file.write_text(dump_toml(p.data))
        _load_point_record(p)
    (out / "sweep.json").write_text(json.dumps(
        {"keys": list(sweep.keys), "points": {p.name: p.values for p in sweep.points}},
        indent=2) + "\n")
    todo = [p for p in sweep.points if p.action in ("run", "restart", "rerun")]
    for p in sweep.points:
        if p.action == "skip":
            echo(f"{p.name}: completed earlier, skipped")
        elif p.action == "failed":
            echo(f"{p.name}: failed earlier, left (--retry-failed runs it again)")
    cores = _cores()
    slots = [cores[(i * sweep.cores_per_job) % len(cores):][:sweep.cores_per_job] or cores
             for i in range(sweep.jobs)]
    free = list(range(sweep.jobs))
    running = {}
    total, done = len(todo), 0
    echo(f"sweep: {len(sweep.points)} points, {total} to run, {sweep.jobs} at a time, "
         f"{sweep.cores_per_job} core(s) each -> {out}")
    code = 0
    with _Stop() as stop:
        while (todo or running) and stop.signum is None:
            while todo and free and stop.signum is None:
                p, slot = todo.pop(0), free.pop(0)
                log = open(p.folder / "log.txt", "a")
                log.write(f"--- {_now()} {p.action}: {' '.join(_command(sweep, p))}\n")
                log.flush()
                entry = {"action": p.action, "started": _now()}
                p.runs.append(entry)
                p.status = "running"
                _save_point_record(p)
                proc = subprocess.Popen(_command(sweep, p), stdout=log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True,
                                        preexec_fn=_child_setup(slots[slot]))
                running[proc] = (p, slot, log, entry, time.perf_counter())
                echo(f"{p.name}: {p.action} started")
            time.sleep(POLL_S)
            for proc in [q for q in running if q.poll() is not None]:
                done += 1
                p = _finish(proc, running.pop(proc), free)
                echo(f"[{done}/{total}] {p.name}: {p.status}"
                     + (f" ({p.runs[-1]['error']})" if p.runs[-1].get("error") else ""))
                write_results(sweep, plots=False)
        if stop.signum is not None:
            echo(f"sweep: stopped by signal {stop.signum}; stopping {len(running)} running "
                 "point(s) (continue with --restart)")
            wall0 = time.time()
            for proc in running:
                _signal_point(proc, signal.SIGTERM)
            t0, written = time.perf_counter(), {}
            while running:
                for proc in [q for q in running if q.poll() is not None]:
                    _finish(proc, running.pop(proc), free, True)
                now = time.perf_counter()
                for proc, item in running.items():
                    if proc not in written and _summary_since(item[0].run_dir, wall0):
                        written[proc] = now
                for proc in [q for q in running if now - t0 > STOP_WAIT_S
                             or now - written.get(q, math.inf) > EXIT_WAIT_S]:
                    _signal_point(proc, signal.SIGKILL)
                    proc.wait()
                    _finish(proc, running.pop(proc), free, True)
                time.sleep(POLL_S)
            code = 128 + stop.signum
    table = write_results(sweep)
    echo(f"sweep: {table} ({sum(p.status == 'completed' for p in sweep.points)} of "
         f"{len(sweep.points)} points completed)")
    if code:
        return code
    return 0 if all(p.status == "completed" for p in sweep.points) else 1


def _finish(proc, item, free, stopped: bool = False) -> Point:
    """Record the end of a point's run (``stopped``: the sweep stopped it)."""
    p, slot, log, entry, t0 = item
    log.close()
    free.append(slot)
    free.sort()
    summary = _read_json(p.run_dir / "summary.json") or {}
    entry["ended"] = _now()
    entry["exit"] = proc.returncode
    entry["wall_s"] = time.perf_counter() - t0
    rc = proc.returncode
    if rc == 0 and summary.get("status") == "completed" and summary.get("steps") == p.steps:
        p.status = "completed"
    elif stopped or rc in (130, 143, -signal.SIGTERM, -signal.SIGINT):
        p.status = "interrupted"
    else:
        p.status = "failed"
        entry["error"] = (summary.get("error") if summary.get("status") == "failed" else None) \
            or _last_line(p.folder / "log.txt")
    entry["status"] = p.status
    _save_point_record(p)
    return p


def _signal_point(proc, signum) -> None:
    try:
        os.killpg(proc.pid, signum)
    except ProcessLookupError:
        pass


def _summary_since(run_dir: Path, since: float) -> bool:
    # file times come from the kernel's coarse clock, a few ms behind time.time()
    try:
        return (run_dir / "summary.json").stat().st_mtime >= since - 0.05
    except OSError:
        return False


def _last_line(path: Path) -> str:
    try:
        lines = [s for s in path.read_text().splitlines() if s.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _scalar(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_outputs(run_dir: Path, outputs=None) -> dict:
    """``{output: value}`` of a completed run folder (see the module's description)."""
    summary = _read_json(run_dir / "summary.json") or {}
    h5 = run_dir / "run.h5"
    series = read_diagnostics(h5) if h5.is_file() else {}
    final = summary.get("final") or {}
    if outputs is None:
        names = [k for k in series if k not in SKIP_SERIES] or list(final)
        outputs = [o for k in names for o in (k, f"{k}:max")]
        outputs += [f"summary.{k}" for k, v in summary.items() if "." in k and _scalar(v)]
    values = {}
    for o in outputs:
        name, _, how = o.partition(":")
        v = math.nan
        if name.startswith("summary.") and not how:
            v = summary.get(name[len("summary."):], math.nan)
        elif not how or how == "final":
            v = final.get(name, math.nan) if name in final else (
                float(series[name][-1]) if name in series and len(series[name]) else math.nan)
        elif name in series and len(series[name]):
            s = np.asarray(series[name], dtype=float)
            v = float({"max": np.nanmax, "min": np.nanmin, "mean": np.nanmean}[how](s))
        values[o] = float(v) if _scalar(v) else math.nan
    return values


def _check_outputs(outputs) -> None:
    for o in outputs or ():
        name, _, how = o.partition(":")
        if not name or (how and how not in REDUCTIONS) or (how and name.startswith("summary.")):
            raise CaseError(f"sweep.outputs: {o!r} is not NAME, NAME:{'|'.join(REDUCTIONS)} or "
                            "summary.KEY")


def write_results(sweep: Sweep, plots: bool = True) -> Path:
    """``results.csv`` (one row per point) and, with ``plots`` and ``sweep.plots``,
    ``plots/<output>.png``; returns the table."""
    rows, outputs = [], list(sweep.outputs or ())
    for p in sweep.points:
        row = {k: v for k, v in p.values.items()}
        summary = _read_json(p.run_dir / "summary.json") or {}
        status = p.status
        if status == "completed":
            if p.results is None:
                p.results = read_outputs(p.run_dir, sweep.outputs)
            vals = p.results
            for o in vals:
                if o not in outputs:
                    outputs.append(o)
        else:
            vals = {}
        walls = [r.get("wall_s") for r in p.runs if _scalar(r.get("wall_s"))]
        row.update(point=p.name, status=status, wall_s=sum(walls) if walls else
                   summary.get("wall_s", math.nan), steps=p.steps, runs=len(p.runs), **vals)
        rows.append(row)
    columns = [*sweep.keys, "point", "status", "wall_s", "steps", "runs", *outputs]
    path = sweep.out / "results.csv"
    tmp = path.with_name(".results.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, columns, restval="", extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else
                            json.dumps(v) if isinstance(v, (list, dict)) else v)
                        for k, v in row.items()})
    os.replace(tmp, path)
    if plots and sweep.plots and outputs:
        plot_results(sweep, rows, outputs)
    return path


def plot_results(sweep: Sweep, rows: list, outputs: list) -> list:
    """``plots/<output>.png``: each output against the first varied key, one curve per
    combination of the others (completed points only)."""
    try:  # matplotlib: an optional dependency (extra "plot"), 0.7 s for pyplot
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    first, others = sweep.keys[0], sweep.keys[1:]
    done = [r for r in rows if r["status"] == "completed"]
    if not done or not _scalar(done[0][first]):
        return []
    folder = sweep.out / "plots"
    folder.mkdir(exist_ok=True)
    groups = {}
    for r in done:
        groups.setdefault(tuple(r[k] for k in others), []).append(r)
    files = []
    fig, ax = plt.subplots(figsize=(5, 3.4))
    fig.subplots_adjust(left=0.22, right=0.97, bottom=0.15, top=0.95)
    for o in outputs:
        ax.clear()
        for combo, rs in groups.items():
            rs = sorted(rs, key=lambda r: r[first])
            label = ", ".join(f"{k.rsplit('.', 1)[-1]} = {v}" for k, v in zip(others, combo))
            ax.plot([r[first] for r in rs], [r.get(o, math.nan) for r in rs], "o-",
                    label=label or None)
        ax.set_xlabel(first)
        ax.set_ylabel(o)
        if others:
            ax.legend(fontsize=8)
        path = folder / (re.sub(r"[^A-Za-z0-9._=-]+", "_", o) + ".png")
        fig.savefig(path, dpi=80)
        files.append(path)
    plt.close(fig)
    return files


def load_sweep_file(path) -> dict:
    """The ``[sweep]`` table of a sweep file, its ``base`` made relative to the caller.

    Raises
    ------
    CaseError
        No ``[sweep]`` table, no ``base``, an unknown key, a ``vary`` that is no table.
    """
    data = load_toml(path)
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise CaseError("sweep: no [sweep] table")
    unknown = sorted(set(data) - {"sweep"}) or sorted(
        set(table) - {"base", "vary", "together", "jobs", "transport", "outputs", "plots"})
    if unknown:
        raise CaseError(f"sweep.{unknown[0]}: unknown key (allowed: base, vary, together, jobs, "
                        "transport, outputs, plots)")
    if not isinstance(table.get("base"), str):
        raise CaseError("sweep.base: give the base case file (relative to the sweep file)")
    for name in ("vary", "together"):
        if not isinstance(table.get(name, {}), dict):
            raise CaseError(f"sweep.{name}: expected a table of KEY = [values]")
    out = dict(table)
    out["base"] = str(Path(path).resolve().parent / table["base"])
    return out


def _cli_values(items, flag: str) -> dict:
    """``{key: values}`` of repeated ``flag KEY=V1,V2,...`` options (:func:`parse_values`)."""
    out = {}
    for item in items or ():
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise CaseError(f"{flag}: {item!r} is not KEY=V1,V2,...")
        out[key.strip()] = parse_values(text, key.strip())
    return out


def sweep_main(args, echo=print) -> int:
    """``cellflow sweep`` (see the module's description); returns the exit status."""
    data = load_toml(args.case)
    if "sweep" in data:
        spec = load_sweep_file(args.case)
    else:
        spec = {"base": args.case, "vary": {}}
    vary = {**(spec.get("vary") or {}), **_cli_values(args.set, "--set")}
    together = {**(spec.get("together") or {}), **_cli_values(args.together, "--together")}
    outputs = args.outputs.split(",") if args.outputs else spec.get("outputs")
    sweep = plan_sweep(spec["base"], vary, args.out,
                       jobs=args.jobs if args.jobs is not None else int(spec.get("jobs", 0)),
                       transport=args.transport or spec.get("transport"),
                       restart=args.restart, retry_failed=args.retry_failed,
                       outputs=outputs, plots=not args.no_plots and spec.get("plots", True),
                       together=together)
    if args.max_points is not None:
        todo = [p for p in sweep.points if p.action in ("run", "restart", "rerun")]
        for p in todo[args.max_points:]:
            p.action = "later"
    return run_sweep(sweep, echo=echo)
