"""The one exception hierarchy of the project.

Every error that a user can cause (bad scenario, missing model, unwritable log) is a
``UserError`` and the ``uvms`` command turns it into a message and exit code 2, never a
traceback. Backend exceptions are wrapped with ``raise ... from``.
"""


class UvmsError(Exception):
    """Base of every error raised by this project."""


class UserError(UvmsError):
    """Bad input from the user: the command exits with code 2 and this message."""

    exit_code = 2


class ConfigError(UserError):
    """A scenario or parameter file is malformed: unknown key, wrong type, missing field."""


class ModelNotFoundError(UserError):
    """A model, mesh or parameter file named by a scenario does not exist."""


class OutputError(UserError):
    """An output path (log, report) cannot be written."""


class SimulationError(UvmsError):
    """A simulation diverged (NaN, blow-up) or could not advance."""


class AllocationError(UvmsError):
    """A thruster allocation problem is ill-posed (rank-deficient, bad weights)."""
