"""The exception hierarchy every part of logs raises (the Rust core maps onto the same classes)."""

from __future__ import annotations


class LogsError(Exception):
    """Base of every error logs raises on purpose."""


class InputError(LogsError, ValueError):
    """Bad input: a wrong shape, dtype, value, option or a malformed file."""


class DatasetError(InputError):
    """A dataset on disk is missing a part or has a part that cannot be read."""


class MapFormatError(InputError):
    """A map file (e.g. a Gaussian PLY) is malformed or truncated."""


class OutputError(LogsError, OSError):
    """An output cannot be written: its folder is missing or read-only, or it would replace a file or folder
    that logs did not write."""


class Terminated(BaseException):  # noqa: N818 - named for the signal, like KeyboardInterrupt
    """SIGTERM arrived: unwinds like KeyboardInterrupt (partial outputs are kept as on Ctrl-C)."""
