"""Device time for the threads that keep a device's deadlines: a driver's stream reader and an
emulator's device threads. Never a thread that calls into ur_rtde: its sendCommand spins until
the script is ready, on a state its own ordinary receive thread updates. A real device's firmware is never
kept from answering by the host's other work, and an emulator on a loaded host must not be either,
or its silence reads as the device's fault (benchmarks/gripper_under_load.py: beside four busy
loops a virtual lab's gripper left four tries of a read unanswered, 1.2 s, several times a
minute); a driver's reader kept from its port by the planner reads as a stalled stream. And the
opposite for a library that polls in a tight sleep loop: a timer slack, so that it wakes less."""

from __future__ import annotations

import os

PRIORITY = 1  # the lowest real-time priority: above every ordinary thread, below the kernel's


def device_thread() -> bool:
    """Put the calling thread under SCHED_RR at ``PRIORITY`` where the process may (root, or
    CAP_SYS_NICE, or an RLIMIT_RTPRIO of at least 1); True if it did. The threads that ask only
    wait on a port, a socket or a timer between short answers, so they cannot hold a core (and
    the kernel keeps 5 % of every second for ordinary threads whatever they do)."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(PRIORITY))
    except (OSError, AttributeError):  # no right to it (PermissionError), or no such call here
        return False
    return True


def realtime_allowed() -> bool:
    """Whether this process may give a thread device time: asked from a throwaway thread, so
    that the caller's own scheduling is left as it was."""
    import threading

    got = []
    probe = threading.Thread(target=lambda: got.append(device_thread()), name="device time probe")
    probe.start()
    probe.join()
    return got[0]


PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30  # prctl(2)


def set_timer_slack(seconds: float) -> bool:
    """Let the kernel wake the calling thread, and every thread it starts after this, up to
    ``seconds`` late from a sleep (prctl PR_SET_TIMERSLACK; Linux only, ordinary threads only),
    so that a library's tight sleep loop wakes at that grain instead of every 50 us + its sleep.
    True if it was set."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(seconds * 1e9)), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def timer_slack() -> float:
    """The calling thread's timer slack, in seconds (0.0 where it cannot be read)."""
    import ctypes

    try:
        value = ctypes.CDLL(None, use_errno=True).prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    except (OSError, AttributeError):
        return 0.0
    return max(value, 0) / 1e9
