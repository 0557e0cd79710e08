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
