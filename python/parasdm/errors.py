"""The exceptions of parasdm: one class per kind of failure of the engine
(``parasdm::ErrorCategory``), and ``ModelError`` for bad model files and models.

Every class derives from :class:`ParasdmError` and from the built-in exception a Python
user would expect (``ValueError`` for bad input, ``ArithmeticError`` for a divergence,
``RuntimeError`` for a solve that did not converge).
"""


class ParasdmError(Exception):
    """Base class of every error parasdm raises."""


class ModelError(ParasdmError, ValueError):
    """The model (a file, a dict, or the arrays of a ``DiscreteMDP``) is malformed.

    ``problems`` lists every problem found, each a dict with ``path`` (the JSON path of the
    offending value, e.g. ``"transitions[3].to[1].prob"``; empty for the model as a whole),
    ``message``, and ``line`` / ``column`` (1-based, for parse errors; else ``None``).
    """

    def __init__(self, message, problems=()):
        super().__init__(message)
        self.problems = list(problems)

    def __reduce__(self):
        return (type(self), (str(self), self.problems))


class SettingsError(ParasdmError, ValueError):
    """A setting (the inverse temperature included) is out of range."""


class UsageError(ParasdmError, ValueError):
    """A call does not fit: an argument of the wrong size, an unknown method name, a
    quantity asked of a model that cannot provide it."""


class DivergenceError(ParasdmError, ArithmeticError):
    """The problem has no finite answer at these parameters and inverse temperature: the
    free energy runs away to -inf, or the deterministic policy cycles forever (discount 1)."""


class NotConvergedError(ParasdmError, RuntimeError):
    """A solve stopped before reaching its tolerance (an iteration cap, a failed linear
    solve, a stalled constrained-policy solver)."""


__all__ = [
    "ParasdmError",
    "ModelError",
    "SettingsError",
    "UsageError",
    "DivergenceError",
    "NotConvergedError",
]
