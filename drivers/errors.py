"""The one base of every error the ``dagrd`` command reports as one line.

It lives in the lowest layer so that every package (drivers, sim_twin, calibration, trials) can
raise one; the CLI catches ``DagrdError`` in one place and prints ``dagrd COMMAND: message``.
"""


class DagrdError(Exception):
    """Reported as one line naming what failed (the option, file and key, or device); the
    command then exits with ``exit_status``."""

    exit_status = 2


class InputError(DagrdError, ValueError):
    """An option, file or key that cannot be used; the message names it and the allowed values."""
