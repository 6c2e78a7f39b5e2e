"""Errors with a user-facing message; the CLI turns UsageError into exit code 2."""


class UsageError(ValueError):
    """Bad command-line input: the message names the flag and the problem."""
