"""``DiscreteMDP``: QuantEcon's ``DiscreteDP`` arguments, parasdm's solvers.

A QuantEcon user switches by changing the import::

    from parasdm import DiscreteMDP as DiscreteDP
    res = DiscreteDP(R, Q, beta).solve(method="policy_iteration")
    res.v, res.sigma, res.num_iter, res.mc

Conventions, and how they map onto parasdm's (docs/math.md §2):

- ``beta`` is the **discount factor**, as in QuantEcon (parasdm's γ). parasdm minimises
  costs; here the rewards ``R`` are maximised: the engine solves the model with cost
  ``c(s, a, s') = -R(s, a)`` and every value is returned with its sign flipped.
- The soft (maximum-entropy) solve takes an **inverse temperature**, the argument
  ``inverse_temperature`` (parasdm's β). As it grows the soft values tend to the hard
  ones from above: ``0 ≤ v_soft - v ≤ (γ/β)·max_s(log|A(s)| + H_max)/(1-γ)``, where
  ``H_max`` is the largest transition entropy of a row (the soft values include the
  entropy of the successors, docs/math.md §2).
"""

import functools

import numpy as np
import scipy.sparse as sp

from . import _native
from .errors import UsageError

_METHODS = {
    "policy_iteration": "policy_iteration",
    "pi": "policy_iteration",
    "value_iteration": "value_iteration",
    "vi": "value_iteration",
    "modified_policy_iteration": "modified_policy_iteration",
    "mpi": "modified_policy_iteration",
    "soft": "soft",
}


class DPSolveResult(dict):
    """The result of :meth:`DiscreteMDP.solve`, a dict with attribute access like
    QuantEcon's ``DPSolveResult``.

    Fields: ``v`` (values, rewards' sign), ``sigma`` (the optimal policy: an action per
    state), ``num_iter`` (policy-iteration steps, value-iteration sweeps, or
    modified-policy-iteration backups), ``residual`` (the final Bellman residual
    ``‖T v - v‖_∞``), ``method``, ``epsilon``, ``max_iter``, ``P_sigma`` (the transition
    matrix of ``sigma``, ``scipy.sparse.csr_matrix``) and ``mc`` (QuantEcon's
    ``MarkovChain`` of ``P_sigma``; it needs ``quantecon``), both built on first access
    (``res.P_sigma`` or ``res["P_sigma"]``; ``dict.get`` and ``in`` see them only after it).
    Hard solves add ``timings``: the seconds the call spent compiling the arrays into the
    engine's sparse form (``"compile"``: 0 with the arrays the constructor compiled, see
    :class:`DiscreteMDP`) and solving (``"solve"``).
    Soft solves add ``policy`` (``μ(a|s)``, an ``(n, m)`` array, zero for infeasible
    actions), ``inverse_temperature``, ``free_energy`` (``Σ_s w_s v(s)``) and
    ``reward_gradient`` (``∂ free_energy / ∂R(s, a)``, an ``(n, m)`` array, by one adjoint
    solve).
    """

    _policy_matrix = None  # builds P_sigma on first access (set by DiscreteMDP.solve)

    def __missing__(self, key):
        if key == "P_sigma" and self._policy_matrix is not None:
            value = self._policy_matrix()
        elif key == "mc" and "sigma" in self:
            try:
                import quantecon
            except ImportError as e:
                raise ImportError("DPSolveResult.mc is QuantEcon's MarkovChain: install quantecon "
                                  "(P_sigma is the same chain as a scipy.sparse matrix)") from e
            value = quantecon.MarkovChain(self["P_sigma"])
        else:
            raise KeyError(key)
        dict.__setitem__(self, key, value)
        return value

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name, value):
        self[name] = value

    def __dir__(self):
        return sorted(set(self.keys()) | {"P_sigma", "mc"})

    def __reduce__(self):
        if self._policy_matrix is not None:
            self["P_sigma"]  # built now: the pickle does not carry the MDP it comes from
        state = {k: v for k, v in self.items() if k != "mc"}
        return (DPSolveResult, (state,))


def _result(mdp, sigma, **fields):
    """A :class:`DPSolveResult` of ``mdp`` whose ``P_sigma`` is built on first access."""
    result = DPSolveResult(sigma=sigma, **fields)
    object.__setattr__(result, "_policy_matrix", functools.partial(mdp.policy_matrix, sigma))
    return result


class DiscreteMDP:
    """A discrete MDP in QuantEcon's ``DiscreteDP(R, Q, beta, s_indices, a_indices)`` forms.

    - Dense: ``R`` of shape ``(n, m)`` (``-inf`` marks an infeasible action) and ``Q`` of
      shape ``(n, m, n)``.
    - State–action pairs: ``R`` of shape ``(L,)``, ``Q`` of shape ``(L, n)`` (a numpy array
      or any ``scipy.sparse`` matrix: it stays sparse), ``s_indices`` and ``a_indices`` of
      length ``L``.

    ``beta`` is the discount factor (``0 < beta ≤ 1``; 1 needs every state to be able to
    stop, which a model without terminal states cannot: use ``beta < 1``). ``weights``
    (default all ones) are the state weights ``w_s`` of the soft free energy
    ``Σ_s w_s v(s)`` that :meth:`solve` differentiates.

    The constructor checks the model (:class:`parasdm.ModelError`: rows that do not sum to
    one, a state without a feasible action, a bad ``beta``) and compiles it into the
    engine's sparse form once; every solve reuses that (the first soft solve compiles its
    own, once). Solves of one object from several threads run at the same time: a call made
    while another is being served compiles a copy for itself.
    """

    def __init__(self, R, Q, beta, s_indices=None, a_indices=None, weights=None):
        if (s_indices is None) != (a_indices is None):
            raise UsageError("give both s_indices and a_indices, or neither")
        if s_indices is None:
            R = np.asarray(R, dtype=float)
            if R.ndim != 2:
                raise UsageError("R must have shape (n, m) without s_indices, got %s" % (R.shape,))
            n, m = R.shape
            Q = Q.toarray() if sp.issparse(Q) else np.asarray(Q, dtype=float)
            if Q.shape != (n, m, n):
                raise UsageError("Q must have shape %s, got %s" % ((n, m, n), Q.shape))
            s_idx, a_idx = np.nonzero(R > -np.inf)
            reward = R[s_idx, a_idx]
            q = sp.csr_matrix(Q[s_idx, a_idx])
        else:
            s_idx = np.asarray(s_indices, dtype=np.int64).ravel()
            a_idx = np.asarray(a_indices, dtype=np.int64).ravel()
            reward = np.asarray(R, dtype=float).ravel()
            q = sp.csr_matrix(Q) if sp.issparse(Q) else sp.csr_matrix(np.asarray(Q, dtype=float))
            if q.shape[0] != len(s_idx):
                raise UsageError("Q has %d rows, s_indices %d entries" % (q.shape[0], len(s_idx)))
            n = q.shape[1]
            m = int(a_idx.max()) + 1 if len(a_idx) else 0
            order = np.lexsort((a_idx, s_idx))
            if not np.array_equal(order, np.arange(len(order))):
                s_idx, a_idx, reward, q = s_idx[order], a_idx[order], reward[order], q[order]
        q = q.tocsr()
        q.sum_duplicates()
        q.eliminate_zeros()
        self.num_states, self.num_actions = int(n), int(m)
        self.beta = float(beta)
        self.s_indices, self.a_indices, self.R, self.Q = s_idx, a_idx, reward, q
        self._weights_given = None if weights is None else np.asarray(weights, dtype=float)
        c = np.ascontiguousarray
        self._native = _native.ArrayMdp(
            self.num_states, self.num_actions, self.beta, c(s_idx, dtype=np.int64),
            c(a_idx, dtype=np.int64), c(reward, dtype=float), c(q.indptr, dtype=np.int64),
            c(q.indices, dtype=np.int64), c(q.data, dtype=float),
            None if self._weights_given is None else c(self._weights_given))
        self._rows = np.full((self.num_states, self.num_actions), -1, dtype=np.int64)
        self._rows[s_idx, a_idx] = np.arange(len(s_idx))

    @property
    def num_sa_pairs(self):
        """The number ``L`` of feasible state–action pairs."""
        return len(self.s_indices)

    def solve(self, method="policy_iteration", v_init=None, epsilon=None, max_iter=None, k=20,
              inverse_temperature=None, tolerance=None, parallel=True):
        """Solves the MDP; returns a :class:`DPSolveResult`.

        ``method``: ``"policy_iteration"`` (``"pi"``), ``"value_iteration"`` (``"vi"``),
        ``"modified_policy_iteration"`` (``"mpi"``, ``k`` partial sweeps per improvement) or
        ``"soft"`` (the maximum-entropy solve at ``inverse_temperature``, by soft policy
        iteration).

        Stopping: value and modified policy iteration stop, as QuantEcon's, at the Bellman
        residual ``epsilon·(1-beta)/(2·beta)`` (``epsilon`` default ``1e-3``), so that the
        values are ``epsilon/2``-close to optimal; policy iteration and the soft solve stop
        at ``tolerance`` (default ``1e-10``) once the policy is stable. ``tolerance``
        overrides either. ``max_iter`` defaults to 100000; a solve that hits it raises
        :class:`parasdm.NotConvergedError` (QuantEcon warns instead). ``v_init`` warm-starts
        the hard solves. ``parallel=False`` keeps a solve on the calling thread.
        """
        try:
            method_name = _METHODS[method]
        except KeyError:
            raise UsageError("unknown method %r: one of %s" % (method, ", ".join(sorted(_METHODS)))) from None
        max_iter = 100000 if max_iter is None else int(max_iter)
        if method_name == "soft":
            if inverse_temperature is None:
                raise UsageError("method='soft' needs inverse_temperature (parasdm's β)")
            return self._solve_soft(float(inverse_temperature), tolerance, max_iter, parallel)
        if tolerance is None:
            if method_name == "policy_iteration":
                tolerance = 1e-10
            else:
                eps = 1e-3 if epsilon is None else float(epsilon)
                tolerance = eps * (1.0 - self.beta) / (2.0 * self.beta)
        if v_init is not None:
            v_init = np.ascontiguousarray(v_init, dtype=float)
        v, sigma, num_iter, residual, (compile_s, solve_s) = self._native.solve_hard(
            method_name, float(tolerance), max_iter, int(k), v_init, bool(parallel))
        return _result(self, sigma, v=v, num_iter=num_iter, residual=residual,
                       method=method_name, epsilon=epsilon, max_iter=max_iter,
                       timings={"compile": compile_s, "solve": solve_s})

    def _solve_soft(self, inverse_temperature, tolerance, max_iter, parallel):
        tolerance = 1e-10 if tolerance is None else float(tolerance)
        v, mu, sigma, gradient, num_iter, residual = self._native.solve_soft(
            inverse_temperature, tolerance, max_iter, False, bool(parallel))
        policy = np.zeros((self.num_states, self.num_actions))
        policy[self.s_indices, self.a_indices] = mu
        weights = self._weights()
        return _result(self, sigma, v=v, num_iter=num_iter, residual=residual,
                       method="soft", epsilon=None, max_iter=max_iter, policy=policy,
                       inverse_temperature=inverse_temperature,
                       free_energy=float(weights @ v),
                       reward_gradient=gradient.reshape(self.num_states, self.num_actions))

    def _weights(self):
        return np.ones(self.num_states) if self._weights_given is None else self._weights_given

    def policy_matrix(self, sigma):
        """The transition matrix ``P_sigma[s, s'] = Q(s'|s, sigma[s])`` of the policy
        ``sigma``, as a ``scipy.sparse.csr_matrix``."""
        rows = self._rows[np.arange(self.num_states), np.asarray(sigma)]
        if np.any(rows < 0):
            raise UsageError("sigma picks an infeasible action")
        return self.Q[rows]

    def __getstate__(self):
        return {"R": self.R, "Q": self.Q, "beta": self.beta, "s_indices": self.s_indices,
                "a_indices": self.a_indices, "weights": self._weights_given}

    def __setstate__(self, state):
        self.__init__(state["R"], state["Q"], state["beta"], state["s_indices"],
                      state["a_indices"], state["weights"])

    def __repr__(self):
        return "DiscreteMDP(num_states=%d, num_actions=%d, num_sa_pairs=%d, beta=%r)" % (
            self.num_states, self.num_actions, self.num_sa_pairs, self.beta)
