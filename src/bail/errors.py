"""The project's exceptions: every user-facing failure is a BailError subclass.

The CLI turns a BailError into one line on stderr and exit status 2.
"""


class BailError(Exception):
    """Base class of all errors caused by user input (files, arguments, environments)."""


class DatasetError(BailError):
    """A dataset file or Minari id is missing, unreadable or malformed."""


class ConfigError(BailError):
    """A command-line argument or configuration value is invalid."""


class EnvError(BailError):
    """An environment id is unknown or does not match the data."""


class CheckpointError(BailError):
    """A run directory or checkpoint is missing, incomplete or tampered with."""


class WriteError(BailError):
    """A file cannot be written (no space left, read-only directory, ...); the old file is intact."""
