"""Package exceptions. Each subclasses the matching built-in and carries the CLI exit code it maps to.

Exit codes (documented in the README):
  0 success, 1 internal error, 2 usage error,
  3 input file missing or unreadable, 4 input file corrupt or of an unsupported format,
  5 the data cannot support the requested operation (missing signals, too few samples),
  6 invalid parameters or configuration, 7 a verification check failed, 8 export failed.
"""

from __future__ import annotations


class Px4mixError(Exception):
    """Base of every error px4mix raises on purpose."""

    exit_code = 1


class InputFileError(Px4mixError, FileNotFoundError):
    """An input path does not exist, is a directory, or cannot be read."""

    exit_code = 3


class LogFormatError(Px4mixError, ValueError):
    """A file is empty, truncated beyond use, corrupt, or not of a format px4mix reads."""

    exit_code = 4


class InsufficientDataError(Px4mixError, ValueError):
    """The log is readable but lacks what the operation needs (signals, samples, rates)."""

    exit_code = 5


class ConfigError(Px4mixError, ValueError):
    """Impossible parameters, a bad scenario or vehicle file, a bad command-line value."""

    exit_code = 6


class VerificationError(Px4mixError, AssertionError):
    """A verification check (bit-exactness, accuracy budget, loopback tolerance) failed."""

    exit_code = 7


class ExportError(Px4mixError, ValueError):
    """A model cannot be exported (unsupported layer, bad identifier, unprovable headroom)."""

    exit_code = 8
