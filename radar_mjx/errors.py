"""Errors with a user-facing message; the CLI turns UsageError into exit code 2 and
EnvironmentProblem into exit code 1, each printed as one line without a traceback."""


class UsageError(ValueError):
    """Bad command-line input: the message names the flag and the problem."""


class EnvironmentProblem(RuntimeError):
    """The machine cannot do what was asked (no OpenGL, no device): the message names the fix."""
