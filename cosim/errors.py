"""Errors that reach the user.

`InputError` is bad input (a scenario, a file, a command-line value): the command line prints its
message on one line and exits with status 2, never with a traceback. `CosimError` is a run that
could not finish (a diverged filter, a failed worker): exit status 1.
"""

from __future__ import annotations


class CosimError(Exception):
    """A run that could not finish; the message says what, where and when."""

    exit_status = 1


class InputError(CosimError):
    """Bad input: the message names the file, the field path, the value and what is allowed."""

    exit_status = 2
