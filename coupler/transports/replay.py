"""Replay transport: one participant fed from a recording instead of live partners.

The participant's inputs are the recorded writes of its partners (the time-level of
each read follows from the recorded scheme exactly as live), and each of its own
writes is compared with the recorded one: with ``verify="raise"`` the first
difference stops the run naming the field and step (bitwise reproduction); with
``verify="report"`` the largest difference per field is collected in
:attr:`ReplayLink.differences` (comparing a swapped solver with the recorded one).
"""

from __future__ import annotations

import numpy as np

from coupler.contract import INIT, ContractError, FIELDS
from runtime.errors import CaseError
from coupler.participant import run_participant
from coupler.record import Recording
from coupler.transports.base import Link


class ReplayMismatch(AssertionError):
    """A replayed participant's write differs from the recording."""


class ReplayLink(Link):
    """Feeds ``role`` from ``recording``.

    Parameters
    ----------
    recording : Recording
    role : str
    verify : {"raise", "report", "off"}
    """

    wants_all = True

    def __init__(self, recording: Recording, role: str, verify: str = "raise"):
        if verify not in ("raise", "report", "off"):
            raise CaseError(f"verify: {verify!r} is not one of raise, report, off")
        if recording.every != 1:
            raise CaseError(f"--recording {recording.directory}: recorded every "
                            f"{recording.every} steps; replay needs record_every = 1")
        self.rec, self.role, self.verify = recording, role, verify
        self.differences: dict[str, float] = {}

    def gather_declarations(self, declaration):
        if declaration.role != self.role:
            raise ContractError(f"replay of {self.role}: the participant fills {declaration.role}")
        others = [d for d in self.rec.declarations if d.role != self.role]
        return others + [declaration]

    def setup(self, plan, nsteps):
        super().setup(plan, nsteps)
        if nsteps > self.rec.nsteps:
            raise CaseError(f"coupling.steps: {nsteps} steps asked, the recording holds "
                            f"{self.rec.nsteps}")

    def send(self, name, step, array, receivers):
        if self.verify == "off" or not self.rec.has(self.role, name):
            return
        ref = self.rec.value(self.role, name, step)
        if ref.shape != array.shape or not np.array_equal(ref, array):
            diff = (float(np.max(np.abs(ref.astype(np.float64) - array)))
                    if ref.shape == array.shape else float("inf"))
            when = "initialization" if step == INIT else f"step {step}"
            if self.verify == "raise":
                raise ReplayMismatch(f"{name}: replayed {self.role} differs from the recording "
                                     f"at {when} (max |difference| = {diff:.3e})")
            self.differences[name] = max(self.differences.get(name, 0.0), diff)
        else:
            self.differences.setdefault(name, 0.0)

    def recv(self, name, step):
        return self.rec.value(FIELDS[name].writer, name, step)


def run_replay(participant, recording, nsteps=None, *, verify="raise", threads=1, out_dir=None,
               on_step=None):
    """Run ``participant`` alone on ``recording`` (a :class:`Recording` or its folder).

    Returns
    -------
    (Result, dict)
        The participant's result and the largest difference per written field.
    """
    rec = recording if isinstance(recording, Recording) else Recording(recording)
    try:
        link = ReplayLink(rec, participant.role, verify)
        result = run_participant(participant, link, rec.nsteps if nsteps is None else nsteps,
                                 rec.scheme, threads=threads, out_dir=out_dir, on_step=on_step)
        return result, dict(link.differences)
    finally:
        if not isinstance(recording, Recording):
            rec.close()
