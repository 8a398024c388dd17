"""Real-time scheduling of a bus node: what a 1 kHz node asks of Linux, and what it got.

A node in real time asks for SCHED_FIFO (so that a runnable node pre-empts everything else on
its core), one CPU of its own (the robot and the controller each on a core, as two boards on a
bus would be), a 1 ns timer slack (a timed sleep then wakes when asked, not up to 50 us late)
and locked memory (no page fault in the loop). Each request may be refused (no privilege, one
CPU, not Linux); the node runs anyway and reports what it was granted, in one line.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _libc():
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


def node_cpu(role: str) -> int | None:
    """The CPU a node of ``role`` ('robot', 'controller') is pinned to: the robot on the first
    CPU it may use, the controller on the last; None with a single CPU."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    if len(cpus) < 2:
        return None
    return cpus[0] if role == "robot" else cpus[-1]


def request_realtime(cpu: int | None, priority: int = 50, lock_memory: bool = True) -> str:
    """Ask for SCHED_FIFO ``priority``, pinning to ``cpu`` (None: not pinned), 1 ns timer
    slack and (``lock_memory``) mlockall; return what was granted, as one line."""
    notes = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        notes.append(f"SCHED_FIFO {priority}")
    except (PermissionError, OSError, AttributeError) as exc:
        notes.append(f"SCHED_FIFO refused ({type(exc).__name__})")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            notes.append(f"CPU {cpu}")
        except (PermissionError, OSError, AttributeError) as exc:
            notes.append(f"pinning refused ({type(exc).__name__})")
    else:
        notes.append("not pinned (one CPU)")
    libc = _libc()
    if libc is not None and libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
        notes.append("timer slack 1 ns")
    else:
        notes.append("timer slack unchanged")
    if lock_memory:
        if libc is not None and libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            notes.append("memory locked")
        else:
            notes.append("memory not locked")
    return ", ".join(notes)


def request_cpu(cpu: int | None) -> str:
    """Lockstep: pin to ``cpu`` only (no real-time priority); what was granted, as one line.

    The two nodes of a lockstep loop wake each other every cycle, and Linux's wake-affine
    placement then tends to put both on one core, where they take turns: measured as a 1 h
    soak at 0.76x real time, 1.03x once pinned apart (docs/benchmarks.md)."""
    if cpu is None:
        return "not pinned (one CPU)"
    try:
        os.sched_setaffinity(0, {cpu})
        return f"CPU {cpu}"
    except (PermissionError, OSError, AttributeError) as exc:
        return f"pinning refused ({type(exc).__name__})"


def request_background(niceness: int = 10, cpu: int | None = None) -> str:
    """For helpers beside the nodes (the recorder): lower priority and, given ``cpu``, that
    CPU only (the controller's: it leaves most of its core idle, while the robot's core is the
    loop's bottleneck); what was granted, as one line."""
    notes = []
    try:
        os.nice(niceness)
        notes.append(f"nice +{niceness}")
    except OSError as exc:
        notes.append(f"nice refused ({type(exc).__name__})")
    if cpu is not None:
        try:
            for tid in os.listdir("/proc/self/task"):  # every thread, those started already
                os.sched_setaffinity(int(tid), {cpu})
            notes.append(f"CPU {cpu}")
        except (PermissionError, OSError, AttributeError) as exc:
            notes.append(f"pinning refused ({type(exc).__name__})")
    return ", ".join(notes)


class node_scheduling:
    """Context manager for a node's loop: real time (``realtime``) or lockstep pinning for a
    node of ``role`` ('robot', 'controller'); ``granted`` says what it got. On exit the calling
    thread's CPU set and policy are restored, so that a node run inside another program (a
    test, a benchmark) leaves it, and the processes it starts later, as they were."""

    def __init__(self, role: str, realtime: bool) -> None:
        self.role, self.realtime = role, realtime
        self.granted = "not requested"
        self._saved: tuple | None = None

    def __enter__(self) -> node_scheduling:
        try:
            self._saved = (os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0))
        except (AttributeError, OSError):
            self._saved = None
        cpu = node_cpu(self.role)
        self.granted = request_realtime(cpu) if self.realtime else request_cpu(cpu)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is None:
            return
        cpus, policy, param = self._saved
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass


class frozen_gc:
    """Context manager for a node's loop: the objects that exist at entry are frozen out of the
    cyclic garbage collector (gc.freeze), so a collection in the loop walks only what the loop
    made. A full collection of everything a node holds (numba, PyBullet, the URDF model) takes
    tens of milliseconds: measured as 15-55 ms stalls of a 1 kHz node."""

    def __enter__(self) -> frozen_gc:
        gc.collect()
        gc.freeze()
        return self

    def __exit__(self, *exc: object) -> None:
        gc.unfreeze()
