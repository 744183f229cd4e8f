"""The two kinds of bad input, shared by every package: a config file and a user's value.

Both end a command with one line naming the file, key or option and what was expected, and exit
code 2 (`nxtform.cli`). They live here, below every package, so that a library module can raise
them without importing the command line.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Bad configuration: the message names the file, the key and what was expected."""


class UsageError(ValueError):
    """A value the user gave (option, name, file) that cannot be used; the message says why."""
