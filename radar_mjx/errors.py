"""Errors with a user-facing message; the CLI turns UsageError into exit code 2 and
EnvironmentProblem into exit code 1, each printed as one line without a traceback."""


class UsageError(ValueError):
    """Bad command-line input: the message names the flag and the problem."""


from radar_mjx.envs.headless import EnvironmentProblem  # noqa: E402,F401  (re-exported: the CLI's exit-code-1 error)

__all__ = ["EnvironmentProblem", "UsageError"]
