"""The interface every transport implements."""

from __future__ import annotations

import abc

import numpy as np

from coupler.contract import Declaration, Plan


class Link(abc.ABC):
    """One participant's end of a transport.

    The participant loop calls, in order: :meth:`gather_declarations` once,
    :meth:`setup` once, then :meth:`recv` / :meth:`release` / :meth:`send` as the
    plan routes the fields, and :meth:`finish` at the end.

    Attributes
    ----------
    role : str
        The participant this end belongs to.
    wants_all : bool
        True when :meth:`send` must see every write, routed or not (replay
        checks them all against the recording).
    """

    role: str
    wants_all: bool = False

    @abc.abstractmethod
    def gather_declarations(self, declaration: Declaration) -> list:
        """Share this participant's declaration; return those of every participant."""

    def setup(self, plan: Plan, nsteps: int) -> None:
        """Allocate buffers (and shared windows) once the plan is known."""
        self.plan, self.nsteps = plan, nsteps

    @abc.abstractmethod
    def send(self, name: str, step: int, array: np.ndarray, receivers: tuple) -> None:
        """Deliver the write of ``name`` at ``step`` to ``receivers`` (roles).

        The array may be changed by the participant once this returns.
        """

    @abc.abstractmethod
    def recv(self, name: str, step: int) -> np.ndarray:
        """The value of ``name`` written at ``step`` (``INIT`` for the initial value)."""

    def buffer(self, name: str, step: int) -> np.ndarray | None:
        """A writable array for the write of ``name`` at ``step`` that :meth:`send`
        delivers without copying, or None (the default: the transport copies)."""
        return None

    def begin_step(self, step: int) -> bool:
        """Whether this participant may start ``step``; False: stop before it (the run
        was asked to stop and every participant stops at the same step).  The default
        never stops (a stopped MPI run is ended by the launcher)."""
        return True

    def release(self, inputs: dict) -> None:
        """The participant is done with ``inputs`` (shared-memory slots may be reused)."""

    def finish(self) -> None:
        """Complete outstanding sends and free resources."""
