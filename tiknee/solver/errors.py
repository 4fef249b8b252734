"""Errors of a run; each keeps the results of the steps that had already converged."""


class SolverError(RuntimeError):
    """Base class: ``results`` holds the StepResults of the steps converged before the failure."""

    def __init__(self, message: str, results=None):
        super().__init__(message)
        self.results = list(results or [])


class DivergenceError(SolverError):
    """The run blew up (NaN, inverted element, energy blow-up)."""


class NotConvergedError(SolverError):
    """A step used its maximum number of increments without reaching the tolerances."""
