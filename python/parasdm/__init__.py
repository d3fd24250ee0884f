"""parasdm: parameterized sequential decision-making problems (Rust core).

- :class:`DiscreteMDP`: a tabular MDP with QuantEcon's ``DiscreteDP`` arguments, solved by
  parasdm's hard (policy / value / modified policy iteration) and soft (maximum-entropy)
  solvers, with the adjoint gradient of the soft values with respect to the rewards.
- :func:`load`, :meth:`Model.from_dict`: model files of the ``parasdm/1`` format (the
  command line's files), solved, annealed and simulated with the command line's reports.
- :func:`sweep`: a grid of scenarios on a local process pool or a Ray cluster.

Every solve releases the GIL. Errors are the classes of :mod:`parasdm.errors`.
"""

from . import errors
from ._mdp import DiscreteMDP, DPSolveResult
from ._model import Model, SimulationResult, SolveResult, load
from ._native import __version__
from ._sweep import sweep
from .errors import *  # noqa: F401,F403 (the exception classes)

__all__ = [
    "DiscreteMDP",
    "DPSolveResult",
    "Model",
    "SolveResult",
    "SimulationResult",
    "load",
    "sweep",
    "errors",
    "__version__",
] + errors.__all__
