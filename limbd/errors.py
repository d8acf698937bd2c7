"""The few exception types the CLI maps to exit codes.

Anything the user can fix (a wrong flag, a bad config, a file that cannot be opened) is a
``UsageError`` and ends the process with exit code 2 and one line on stderr; a failure at run
time that is not the user's input (a device that never answers) is a ``RuntimeFailure``, exit 1.
Messages say what and where, e.g. ``config /etc/limbd.toml: [body] shank_length_m must be > 0``.
"""

from __future__ import annotations


class LimbdError(Exception):
    """Base of limbd's own errors; ``exit_code`` is what the CLI returns."""

    exit_code = 1


class UsageError(LimbdError):
    """Bad usage, bad config or unreadable input: exit code 2."""

    exit_code = 2


class ConfigError(UsageError):
    """A config file or value that cannot be used."""


class RuntimeFailure(LimbdError):
    """The job could not be done for a reason outside the user's input: exit code 1."""
