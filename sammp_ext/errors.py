"""Errors raised on bad input. Each names the file, row, column or key and what was expected."""

from __future__ import annotations


class SammpError(Exception):
    """Base class of every error this library raises on purpose (the CLI prints it, exit 2)."""


class DataError(SammpError, ValueError):
    """A data file is malformed: the message names the file, the row or column and the fault."""


class ConfigError(SammpError, ValueError):
    """A config file or override is wrong: the message names the file, the key and the fault."""


class CacheError(SammpError):
    """A cache is missing, of another schema version, or inconsistent."""


class FolderLocked(SammpError):
    """Another job holds the lock of a run or cache folder (the message names its pid)."""
