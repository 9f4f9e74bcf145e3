"""Errors raised by the identification package."""
from __future__ import annotations


class IdentificationError(ValueError):
    """Identification cannot go on: bad input, or the filter diverged.

    ``trial`` (name) and ``time_s`` say where, when known; the message says what and why.
    """

    def __init__(self, message: str, trial: str | None = None, time_s: float | None = None):
        where = []
        if trial is not None:
            where.append(f"trial {trial!r}")
        if time_s is not None:
            where.append(f"t={time_s:.2f} s")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)
        self.reason = message
        self.trial = trial
        self.time_s = time_s


class Cancelled(Exception):
    """The caller's cancel event was set while identification was running."""
