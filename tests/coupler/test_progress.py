"""The progress lines: the time left is estimated after a warm-up (a first step slowed by
compilation does not count), from the steps a restarted run computes; the start-up and the
final writing are shown; the last line gives the wall time of the steps."""

import io
import re

import pytest

from runtime import progress
from runtime.progress import Progress


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(progress.time, "perf_counter", c)
    return c


def _left(line):
    m = re.search(r"([\d.]+) (s|min) left", line)
    return float(m.group(1)) * (60 if m.group(2) == "min" else 1)


def test_estimate_leaves_out_the_warm_up(clock):
    """200 steps: 5 s of start-up, a first step of 30 s (compilation), then 0.1 s per step.
    The first line printed already says 0.1 s per remaining step (the mean since the start,
    the earlier estimate, gives 116 min after the first step, 10 min at step 11)."""
    out = io.StringIO()
    bar = Progress(200, "coupled run", stream=out)
    bar.phase("starting flow, membrane, transport")
    clock.t = 5.0 + 30.0
    bar.update(1)
    for done in range(2, 201):
        clock.t += 0.1
        bar.update(done)
    bar.close()
    bar.phase("writing run.h5, summary.json")
    lines = out.getvalue().splitlines()
    assert lines[0] == "coupled run: starting flow, membrane, transport"
    first = lines[1]
    done = int(re.search(r": (\d+)/200", first).group(1))
    assert done == 11  # after the warm-up: min(10, 200 // 20) steps
    assert _left(first) == pytest.approx(0.1 * (200 - done), rel=0.05)
    assert all(_left(ln) == pytest.approx(0.1 * (200 - int(re.search(r": (\d+)/", ln)
                                                              .group(1))), abs=0.5)
               for ln in lines[1:-2])
    assert len(lines[1:-2]) <= 11  # then one line per 10 %
    # the wall time, the start-up with the compiled first step, the steady time per step
    assert lines[-2] == "coupled run: done, 200 steps in 55 s (until the first step 35 s, " \
                        "then 100 ms per step)"
    assert lines[-1] == "coupled run: writing run.h5, summary.json"


def test_restarted_run_estimates_from_the_steps_it_computes(clock):
    """A restart from step 900 of 1000 at 0.2 s per step: the time left is that of the 100
    steps left, not scaled by the 900 restored ones."""
    out = io.StringIO()
    bar = Progress(1000, "coupled run", stream=out, start=900)
    clock.t = 3.0
    for done in range(901, 1001):
        clock.t += 0.2
        bar.update(done)
    bar.close()
    lines = out.getvalue().splitlines()
    first = lines[0]
    done = int(re.search(r": (\d+)/1000", first).group(1))
    assert done == 906  # after the warm-up: min(10, 100 // 20) = 5 steps
    assert _left(first) == pytest.approx(0.2 * (1000 - done), rel=0.05)
    assert lines[-1] == "coupled run: done, 100 steps in 23 s (until the first step 3.2 s, " \
                        "then 200 ms per step)"


@pytest.mark.parametrize("quiet", [False, True])
def test_spin_up_is_shown(tmp_path, capsys, quiet):
    """A real coupled cross-slot (12 across, flow alone) spins up 300 steps: the progress
    shows the spin-up with its largest speed and a closing line, and prints nothing with
    the progress off (--quiet)."""
    from coupler.config import case_from_dict
    from coupler.launch import run_case

    case = case_from_dict({
        "coupling": {"steps": 3, "transport": "inprocess", "plots": False},
        "flow": {"scene": "crossslot", "resolution": 12, "arm_length": 2.0, "u_mean": 0.02,
                 "tau": 0.6, "spinup_steps": 300, "background": "off"}})
    run_case(case, tmp_path / "out", progress=not quiet)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("flow spin-up:")]
    if quiet:
        assert lines == [], err
        return
    assert lines[-1].startswith("flow spin-up: done (|u|max 0.0") and "300 steps" in lines[-1]
    counts = [int(m.group(1)) for ln in lines if (m := re.match(r"flow spin-up: (\d+)/300", ln))]
    assert counts and counts == sorted(counts) and counts[-1] == 300, lines
