"""MPMD transport over MPI: one executable per participant.

``COMM_WORLD`` holds every participant; it is split by participant (one rank
each for now).  Declarations and results are small Python objects (lowercase
mpi4py calls); field data moves with the uppercase buffer calls:

- volume fields (``FieldSpec.volume``: lattice fields) whose writer and reader
  share a node (``Split_type(COMM_TYPE_SHARED)``) go through an MPI shared-memory
  window (``Win.Allocate_shared``) with two slots: the writer copies into a free
  slot (or, zero copy, computes its output directly in the slot that :meth:`MPILink.buffer`
  hands out), synchronises the window and sends the reader a 16-byte notice; the reader
  works on a read-only view of the slot and sends an acknowledgement when its
  stage is done, which frees the slot;
- everything else goes as messages: ``Isend`` of a copy (at most two outstanding
  per field and reader, so a slow reader throttles its writer instead of filling
  memory) into preallocated receive buffers.

Sends never wait for the reader's receive order, so no order of stages deadlocks.
Waiting sleeps between tests instead of spinning (:func:`wait`), so a participant
waiting for its inputs leaves the core to one that computes.
A participant that fails writes ``failed.<role>.txt`` into the run folder and
calls ``COMM_WORLD.Abort``, which stops every process of the run at once.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np
from mpi4py import MPI

from coupler.contract import FIELDS, ContractError
from runtime.errors import CaseError
from coupler.transports.base import Link

__all__ = ["MPILink", "TRANSFERS"]

_NAMES = list(FIELDS)
TRANSFERS = ("auto", "shared", "messages")


MAX_POLL_S = 1e-3
"""Longest sleep between two tests of a pending receive (see :func:`wait`)."""


STOP_REQUESTED = threading.Event()
"""Set in a participant process when the launcher asks the run to stop (``DIR/.stop``,
:mod:`coupler.launch`): the participants agree on one step to stop at
(:meth:`MPILink.begin_step`)."""


def wait(request, idle=None) -> None:
    """Complete ``request`` without spinning a core.

    MPICH waits by busy polling; with more participants than cores (3 on 2) a
    waiting participant would take the core of a computing one.  Testing with an
    exponentially growing sleep (10 us up to :data:`MAX_POLL_S`) frees the core
    at the cost of at most that latency per message.  ``idle`` is called between
    two tests.
    """
    delay = 1e-5
    while not request.Test():
        if idle is not None:
            idle()
        time.sleep(delay)
        delay = min(2 * delay, MAX_POLL_S)


def _tag(name: str, kind: int) -> int:
    return 8 * _NAMES.index(name) + kind


DATA, NOTICE, ACK = 1, 2, 3


class MPILink(Link):
    """This process's end of an MPMD run.

    Parameters
    ----------
    role : str
        The participant this process runs.
    transfer : {"auto", "shared", "messages"}
        How volume fields move: shared memory when on one node (auto), always
        shared memory (an error across nodes), or always messages.
    comm : MPI.Comm, optional
        The run's communicator (``COMM_WORLD``).
    """

    def __init__(self, role: str, transfer: str = "auto", comm=None):
        if transfer not in TRANSFERS:
            raise CaseError(f"coupling.transfer: {transfer!r} is not one of {', '.join(TRANSFERS)}")
        self.role, self.transfer = role, transfer
        self.world = comm or MPI.COMM_WORLD
        wait(self.world.Ibarrier())  # partners may still be importing: do not spin meanwhile
        roles = self.world.allgather(role)
        for r in set(roles):
            if roles.count(r) > 1:
                raise CaseError(f"participant {r!r} runs on {roles.count(r)} ranks; one rank "
                                "per participant is supported so far")
        self.rank_of = {r: i for i, r in enumerate(roles)}
        self.comm = self.world.Split(color=sorted(set(roles)).index(role), key=self.world.rank)
        self.node = self.world.Split_type(MPI.COMM_TYPE_SHARED, key=self.world.rank)
        leader = self.node.bcast(self.world.rank, root=0)
        self.node_of = self.world.allgather(leader)
        self.node_rank = self.world.allgather(self.node.rank)
        self.windows: dict[str, tuple] = {}
        self.shm_readers: dict[str, tuple] = {}
        self.held: list[tuple[str, int]] = []
        self.slot_owner: dict[tuple, deque] = {}
        self.next_slot: dict[str, int] = {}
        self.pending: dict[tuple, deque] = {}
        self.buffers: dict[str, np.ndarray] = {}
        self.stopcomm = self.world.Dup()  # the stop agreement's one collective
        self.started: int | None = None
        self.stop_at: int | None = None
        self._stop_req = None
        self._stop_mine = np.zeros(1, np.int64)
        self._stop_max = np.zeros(1, np.int64)

    def _post_stop(self, value: int) -> None:
        self._stop_mine[0] = value
        self._stop_req = self.stopcomm.Iallreduce(self._stop_mine, self._stop_max, op=MPI.MAX)

    def _idle(self) -> None:
        """While waiting: join the stop agreement with the step after the one under way."""
        if self._stop_req is None and STOP_REQUESTED.is_set():
            self._post_stop(0 if self.started is None else self.started + 1)

    def _wait(self, request) -> None:
        wait(request, self._idle)

    def begin_step(self, step):
        """Whether to start ``step``; once a stop is requested, after the agreement.

        Each participant proposes, when it first sees the request, the first step it
        has not started (at a step boundary: ``step``; while waiting inside a step: the
        next one) and starts no step before the maximum of the proposals is known: the
        run stops there, a step no participant has passed, and every participant can
        complete it (its inputs come from earlier steps)."""
        if self.stop_at is None:
            if self._stop_req is None and STOP_REQUESTED.is_set():
                self._post_stop(step)
            if self._stop_req is not None:
                wait(self._stop_req)
                self.stop_at = int(self._stop_max[0])
        if self.stop_at is not None and step >= self.stop_at:
            return False
        self.started = step
        return True

    def gather_declarations(self, declaration):
        return self.world.allgather(declaration)

    def setup(self, plan, nsteps):
        super().setup(plan, nsteps)
        for name in sorted(plan.readers):
            f = FIELDS[name]
            if not f.volume:
                continue
            w = self.rank_of[f.writer]
            readers = tuple(r for r in plan.readers[name]
                            if self.transfer != "messages"
                            and self.node_of[self.rank_of[r]] == self.node_of[w])
            if self.transfer == "shared" and len(readers) < len(plan.readers[name]):
                raise CaseError(f"coupling.transfer: 'shared', but a reader of {name} is on "
                                "another node than its writer")
            if not readers:
                continue
            shape, dtype = plan.shapes[name], plan.dtypes[name]
            nbytes = int(np.prod(shape)) * dtype.itemsize
            mine = self.world.rank == w
            win = MPI.Win.Allocate_shared(2 * nbytes if mine else 0, dtype.itemsize,
                                          comm=self.node)
            if self.node_of[self.world.rank] == self.node_of[w]:
                buf, _ = win.Shared_query(self.node_rank[w])
                slots = np.ndarray((2,) + shape, dtype=dtype, buffer=buf)
            else:
                slots = None
            win.Lock_all(MPI.MODE_NOCHECK)
            self.windows[name] = (win, slots)
            self.shm_readers[name] = readers
            self.next_slot[name] = 0
            for r in readers:
                self.slot_owner[(name, r)] = deque()
        for name, readers in plan.readers.items():
            if self.role in readers and self.role not in self.shm_readers.get(name, ()):
                if not FIELDS[name].once:
                    self.buffers[name] = np.empty(plan.shapes[name], plan.dtypes[name])

    def _wait_ack(self, name, reader):
        ack = np.empty(1, np.int64)
        self._wait(self.world.Irecv(ack, source=self.rank_of[reader], tag=_tag(name, ACK)))
        self.slot_owner[(name, reader)].popleft()

    def _free_slot(self, name):
        """The next slot of ``name``'s window, once every reader has released it."""
        s = self.next_slot[name]
        for r in self.shm_readers[name]:
            while s in self.slot_owner[(name, r)]:
                self._wait_ack(name, r)
        return s

    def buffer(self, name, step):
        """The free window slot of a shared volume field (zero copy), else None.

        Only when every reader of the field reads it through this window: a reader
        by message would get the copy that :meth:`send` makes anyway."""
        if name not in self.windows:  # set up together with shm_readers[name]
            return None
        readers = self.plan.receivers(name, step, self.nsteps)
        if any(r not in self.shm_readers[name] for r in readers):
            return None
        return self.windows[name][1][self._free_slot(name)]

    def send(self, name, step, array, receivers):
        shm = [r for r in receivers if r in self.shm_readers.get(name, ())]
        if shm:
            win, slots = self.windows[name]
            s = self._free_slot(name)
            self.next_slot[name] = 1 - s
            if not (array.ctypes.data == slots[s].ctypes.data and array.shape == slots[s].shape
                    and array.dtype == slots[s].dtype):
                slots[s][...] = array  # the participant did not write into buffer()
            win.Sync()
            notice = np.array([s, step], np.int64)
            for r in shm:
                self.world.Send(notice, dest=self.rank_of[r], tag=_tag(name, NOTICE))
                self.slot_owner[(name, r)].append(s)
        for r in receivers:
            if r in shm:
                continue
            q = self.pending.setdefault((name, r), deque())
            while len(q) >= 2:
                self._wait(q.popleft()[0])
            buf = np.array(array, copy=True)
            q.append((self.world.Isend(buf, dest=self.rank_of[r], tag=_tag(name, DATA)), buf))

    def recv(self, name, step):
        f = FIELDS[name]
        src = self.rank_of[f.writer]
        if self.role in self.shm_readers.get(name, ()):
            notice = np.empty(2, np.int64)
            self._wait(self.world.Irecv(notice, source=src, tag=_tag(name, NOTICE)))
            if notice[1] != step:
                raise ContractError(f"{name}: {self.role} expected the write of step {step}, "
                                    f"got step {notice[1]} (routing error)")
            win, slots = self.windows[name]
            win.Sync()
            view = slots[notice[0]].view()
            view.flags.writeable = False
            self.held.append((name, step))
            return view
        buf = self.buffers.get(name)
        if buf is None:
            buf = np.empty(self.plan.shapes[name], self.plan.dtypes[name])
        self._wait(self.world.Irecv(buf, source=src, tag=_tag(name, DATA)))
        return buf

    def release(self, inputs):
        for name, step in self.held:
            self.world.Send(np.array([step], np.int64),
                            dest=self.rank_of[FIELDS[name].writer], tag=_tag(name, ACK))
        self.held.clear()

    def finish(self):
        self.release({})
        for q in self.pending.values():
            while q:
                self._wait(q.popleft()[0])
        for name in sorted(self.windows):
            win, _ = self.windows[name]
            for r in self.shm_readers[name]:
                while self.slot_owner.get((name, r)):
                    self._wait_ack(name, r)
            win.Unlock_all()
            win.Free()
        self.windows.clear()

    def gather(self, obj):
        """Gather a Python object from every participant on world rank 0 (None elsewhere)."""
        self._wait(self.world.Ibarrier())
        return self.world.gather(obj, root=0)

    def abort(self, code: int = 1) -> None:
        """Stop every process of the run."""
        self.world.Abort(code)

