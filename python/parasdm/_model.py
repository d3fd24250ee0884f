"""Model files of the ``parasdm/1`` format and the reports of solving and simulating them.

The reports are the command line's: ``Model.solve(...).to_dict()`` equals the JSON that
``parasdm solve FILE`` writes with the same options, and ``Model.simulate(...).to_dict()``
the JSON of ``parasdm simulate FILE`` (both are made by the same library functions).
"""

import copy
import json
import os

import numpy as np

from . import _native


class Model:
    """A model of the ``parasdm/1`` format (see docs/cli.md for the kinds and fields).

    Build one with :func:`load` or :meth:`from_dict`; both validate the model and raise
    :class:`parasdm.ModelError` listing every problem with its JSON path. A model is
    immutable and pickles as its JSON text. It is compiled once and the compiled model kept
    for every call (a ``placement: anneal`` network is placed by the first call that needs
    it: ``solve``, ``anneal``, ``simulate``, ``parameters`` or ``gradient``).
    """

    __slots__ = ("_native",)

    def __init__(self, native):
        self._native = native

    @classmethod
    def from_dict(cls, d):
        """The model described by the dict ``d`` (the content of a model file)."""
        return cls.from_json(json.dumps(d))

    @classmethod
    def from_json(cls, text):
        """The model described by the JSON text ``text``."""
        model = cls(_native.Model.from_json(text))
        model.validate()
        return model

    def to_dict(self):
        """The model as the dict of its file."""
        return json.loads(self._native.to_json())

    def to_json(self):
        """The model as the text of its file."""
        return self._native.to_json()

    @property
    def kind(self):
        """The file's ``kind``: ``tabular``, ``small_cells``, ``clustering`` or ``uav_network``."""
        return self._native.kind

    @property
    def name(self):
        """The file's ``name`` (``None`` if it has none)."""
        return self._native.name

    def validate(self):
        """Checks the model (without annealing a ``placement: anneal`` network) and returns
        the summary line of ``parasdm validate``; raises :class:`parasdm.ModelError`."""
        return self._native.validate()

    def solve(self, beta=None, method=None, tolerance=None, max_iterations=None, route=None):
        """``parasdm solve``: with ``beta`` (the inverse temperature), the soft fixed point at
        that β with the parameters as given; without, at the file's β, or by annealing when
        the model has manipulable parameters. ``method`` is ``"auto"``,
        ``"policy_iteration"`` or ``"value_iteration"``; ``route`` (files with constraints)
        ``"fast"`` or ``"conic"``. Returns a :class:`SolveResult`."""
        return SolveResult(json.loads(self._native.solve_json(
            beta=beta, method=method, tolerance=tolerance, max_iterations=max_iterations,
            route=route)))

    def anneal(self, method=None, tolerance=None, max_iterations=None, route=None):
        """Deterministic annealing of the manipulable parameters (the file's
        ``solver.annealing`` schedule): ``parasdm solve`` of a model with manipulable
        parameters. Raises :class:`parasdm.UsageError` for a model without any."""
        return SolveResult(json.loads(self._native.solve_json(
            method=method, tolerance=tolerance, max_iterations=max_iterations, route=route,
            anneal=True)))

    def simulate(self, horizon=None, beta=None):
        """``parasdm simulate``: the closed loop of a ``uav_network`` model, of a
        ``clustering`` model with moving points, or of a ``tabular`` model with prescribed or
        manipulable blocks, to ``horizon`` (default: the file's).
        Returns a :class:`SimulationResult`."""
        return SimulationResult(json.loads(self._native.simulate_json(horizon=horizon, beta=beta)))

    def parameters(self):
        """The parameters θ of the compiled model, flat (every state's block, then every
        action's), as a numpy array."""
        return self._native.parameters()

    def gradient(self, beta=None):
        """``∂𝒱/∂θ`` at ``beta`` (default: the file's β, else 1) for every component of
        :meth:`parameters`, by one adjoint solve (docs/math.md §3)."""
        return self._native.gradient(beta=beta)

    def __reduce__(self):
        return (Model.from_json, (self._native.to_json(),))

    def __eq__(self, other):
        return isinstance(other, Model) and self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash(self._native.to_json())

    def __repr__(self):
        return "Model(kind=%r, name=%r)" % (self.kind, self.name)


def load(path):
    """The model in the file at ``path``, validated (:class:`parasdm.ModelError` lists every
    problem with its JSON path; a missing file raises ``FileNotFoundError``)."""
    model = Model(_native.Model.load(os.fspath(path)))
    model.validate()
    return model


class _Report:
    """A report of the command line, kept as its JSON dict."""

    __slots__ = ("_report",)

    def __init__(self, report):
        self._report = report

    def to_dict(self):
        """The report as the command line writes it (a deep copy)."""
        return copy.deepcopy(self._report)

    def __getstate__(self):
        return self._report

    def __setstate__(self, state):
        self._report = state

    def __eq__(self, other):
        return type(self) is type(other) and self._report == other._report

    __hash__ = None


class SolveResult(_Report):
    """The report of ``parasdm solve`` (docs/cli.md, "Output"): the soft fixed point at one β
    (or at the end of annealing), its gradient and the hard (arg-min) routes. Arrays are
    ordered as :attr:`states`."""

    __slots__ = ()

    @property
    def model(self):
        """The model's name."""
        return self._report.get("model")

    @property
    def beta(self):
        """The inverse temperature β solved at."""
        return self._report["beta"]

    @property
    def free_energy(self):
        """``𝒱 = Σ_s ρ_s V*(s)``."""
        return self._report["free_energy"]

    @property
    def states(self):
        """The state names, in the model's order."""
        return list(self._report["value"])

    @property
    def value(self):
        """``V*(s)`` of every state, as a numpy array."""
        return np.array(list(self._report["value"].values()), dtype=float)

    @property
    def policy(self):
        """``μ*(a|s)``: a dict by state name of dicts by action name."""
        return self._report["policy"]

    @property
    def gradient(self):
        """``∂𝒱/∂θ`` of every manipulable block: a dict by owner name of numpy arrays."""
        return {k: np.array(v, dtype=float) for k, v in self._report["gradient"].items()}

    @property
    def parameters(self):
        """Every parameter block: a dict by owner name of numpy arrays."""
        return {k: np.array(v, dtype=float) for k, v in self._report["parameters"].items()}

    @property
    def hard_cost(self):
        """The expected cost of the arg-min policy (``None`` if it could not be evaluated)."""
        return self._report["hard_cost"]

    @property
    def hard_policy(self):
        """The arg-min action of each state, by name (``None`` for terminal states)."""
        return self._report["hard_policy"]

    @property
    def iterations(self):
        """Value-iteration sweeps or policy-iteration steps."""
        return self._report["iterations"]

    @property
    def residual(self):
        """The final Bellman residual."""
        return self._report["residual"]

    @property
    def warnings(self):
        """Anything the numbers do not say."""
        return list(self._report.get("warnings", []))

    def __repr__(self):
        return "SolveResult(model=%r, beta=%r, free_energy=%r, hard_cost=%r)" % (
            self.model, self.beta, self.free_energy, self.hard_cost)


class SimulationResult(_Report):
    """The report of ``parasdm simulate`` (docs/cli.md): the step records and the
    trajectory. :meth:`steps` gives a step field over all accepted steps as a numpy array."""

    __slots__ = ()

    @property
    def model(self):
        """The model's name."""
        return self._report.get("model")

    @property
    def stop(self):
        """Why the run ended (the horizon, or a flagged blow-up of the law)."""
        return self._report["stop"]

    def steps(self, field):
        """The step record ``field`` (``"t"``, ``"free_energy"``, ``"grad_norm"``,
        ``"control_norm"``, ...) of every accepted step, as a numpy array."""
        return np.array([s[field] for s in self._report["steps"]], dtype=float)

    @property
    def t(self):
        """The times of the accepted steps."""
        return self.steps("t")

    @property
    def free_energy(self):
        """``𝒱(t)`` at the accepted steps."""
        return self.steps("free_energy")

    @property
    def frames(self):
        """The trajectory: one dict per output frame."""
        return self._report["frames"]

    def __repr__(self):
        return "SimulationResult(model=%r, steps=%d, frames=%d)" % (
            self.model, len(self._report["steps"]), len(self._report["frames"]))
