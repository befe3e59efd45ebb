"""Exceptions shared by every stage.

The CLI maps them to exit codes: :class:`InputError` -> 2 (bad input, one line naming the file),
:class:`NothingFoundError` -> 3 (nothing measurable), anything else is a bug and keeps its traceback.
"""


class FusedgeError(Exception):
    """Base class of fusedge's own errors."""


class InputError(FusedgeError, ValueError):
    """Bad input: missing, truncated or malformed file, wrong shape, NaNs, inconsistent calibration.

    The message is one line and names the file (or the argument) and the problem: ``path`` is the
    file, or the name of the Python argument (``"cloud_scale"``); the CLI shows an argument's name
    as its option (``--cloud-scale``). ``problem`` is the message without the name.
    """

    def __init__(self, message: str, path=None):
        self.path = None if path is None else str(path)
        self.problem = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class ShapeError(InputError):
    """An array argument has the wrong shape or dtype."""


class EstimationError(FusedgeError, RuntimeError):
    """Degenerate data or non-convergence (too few points, singular system, ICP diverged)."""


class NothingFoundError(FusedgeError):
    """The input was valid but no measurable feature was found (exit code 3)."""
