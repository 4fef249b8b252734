"""The Taichi explicit solver: model, elements, constraints, damping and the load-step driver."""

from .constraints import FixedDofs, RigidBody, Springs, Tie
from .contact import ContactPair
from .control import Control
from .damping import AdaptiveDamping, FixedDamping, KineticDamping
from .errors import DivergenceError, NotConvergedError, SolverError
from .model import Model
from .solver import LoadStep, Solver, StepResult

__all__ = ["ContactPair", "Model", "Solver", "LoadStep", "StepResult", "Control", "FixedDofs", "RigidBody", "Springs",
           "Tie", "AdaptiveDamping", "FixedDamping", "KineticDamping", "SolverError", "DivergenceError",
           "NotConvergedError"]
