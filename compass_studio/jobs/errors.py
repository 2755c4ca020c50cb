"""The jobs' errors: one base class carrying the command line's exit status.

Owns `JobError` (exit status in `exit_code`, a one-line `str()`), `BadInput` (2: an unusable
file or argument) and `JobFailed` (1: the job ran but could not do what was asked). Jobs raise
only these (or let a programming error through); `cli.py` prints `str(error)` as one line and
exits with `error.exit_code`. Pure, any thread.
"""

from __future__ import annotations

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "BadInput", "JobError", "JobFailed"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class JobError(Exception):
    """A job could not run as asked; `str()` is one line, `exit_code` the process status."""

    exit_code = EXIT_FAILED

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()) or type(self).__name__)


class BadInput(JobError):
    """Bad input (a file or an argument): exit status 2."""

    exit_code = EXIT_BAD_INPUT


class JobFailed(JobError):
    """The job ran but did not succeed (no unit, link lost for good, record not stored): 1."""

    exit_code = EXIT_FAILED
