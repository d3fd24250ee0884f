"""DiscreteMDP against QuantEcon's DiscreteDP on seeded random instances, in both argument
forms, and the soft solve against its own independent routes (β → ∞, finite differences,
the occupancy)."""

import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp

import parasdm
from conftest import dense_from_sa, random_sa_mdp

qe = pytest.importorskip("quantecon")

SEEDS = range(6)


def greedy_gap(R, Q, s_idx, a_idx, beta, v, n):
    """Per state, the gap between the best and the second-best action value at v (inf for a
    single action): a policy comparison is meaningful where it is not a near tie."""
    q = R + beta * (Q @ v)
    best = np.full(n, -np.inf)
    second = np.full(n, -np.inf)
    for r, s in enumerate(s_idx):
        if q[r] > best[s]:
            best[s], second[s] = q[r], best[s]
        elif q[r] > second[s]:
            second[s] = q[r]
    return best - second


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("method", ["policy_iteration", "value_iteration", "modified_policy_iteration"])
def test_sa_form_matches_quantecon(seed, method):
    n, m = 60, 4
    R, Q, s_idx, a_idx = random_sa_mdp(seed, n, m, successors=5)
    beta = 0.9
    ref = qe.markov.DiscreteDP(R, Q, beta, s_idx, a_idx).solve(
        method="policy_iteration")
    eps = 1e-9
    res = parasdm.DiscreteMDP(R, Q, beta, s_idx, a_idx).solve(method=method, epsilon=eps)
    # VI/MPI stop eps/2-close to v*, PI to tolerance / (1 - beta)
    np.testing.assert_allclose(res.v, ref.v, rtol=0, atol=1e-8)
    order = np.lexsort((a_idx, s_idx))
    gap = greedy_gap(R[order], Q[order], s_idx[order], a_idx[order], beta, ref.v, n)
    clear = gap > 1e-6
    assert clear.sum() > n // 2
    np.testing.assert_array_equal(res.sigma[clear], ref.sigma[clear])
    assert res.num_iter >= 1
    assert res.residual <= 1e-8


@pytest.mark.parametrize("seed", SEEDS)
def test_dense_form_matches_quantecon(seed):
    n, m = 30, 3
    R, Q, s_idx, a_idx = random_sa_mdp(100 + seed, n, m, successors=4)
    Rd, Qd = dense_from_sa(R, Q, s_idx, a_idx, n, m)
    beta = 0.95
    ref = qe.markov.DiscreteDP(Rd, Qd, beta).solve(method="policy_iteration")
    res = parasdm.DiscreteMDP(Rd, Qd, beta).solve(method="policy_iteration")
    np.testing.assert_allclose(res.v, ref.v, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(res.sigma, ref.sigma)
    # the Markov chain of the policy is QuantEcon's
    np.testing.assert_allclose(res.mc.P.toarray() if sp.issparse(res.mc.P) else res.mc.P,
                               ref.mc.P.toarray() if sp.issparse(ref.mc.P) else ref.mc.P)


def test_sparse_q_stays_sparse_and_matches_dense_q():
    n, m = 40, 3
    R, Q, s_idx, a_idx = random_sa_mdp(7, n, m, successors=3)
    sparse = parasdm.DiscreteMDP(R, sp.csc_matrix(Q), 0.9, s_idx, a_idx)
    dense = parasdm.DiscreteMDP(R, Q.toarray(), 0.9, s_idx, a_idx)
    assert sp.issparse(sparse.Q) and sparse.Q.nnz == Q.nnz
    a, b = sparse.solve(), dense.solve()
    np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-12)
    assert sp.issparse(a.P_sigma) and a.P_sigma.shape == (n, n)


def test_soft_solution_tends_to_the_hard_one_from_above():
    n, m = 50, 4
    R, Q, s_idx, a_idx = random_sa_mdp(3, n, m, successors=3)
    mdp = parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx)
    hard = mdp.solve()
    bound_per_beta = 0.9 * (np.log(m) + np.log(3)) / (1 - 0.9)
    for temperature in (10.0, 1e3, 1e6):
        soft = mdp.solve(method="soft", inverse_temperature=temperature)
        gap = soft.v - hard.v
        assert np.all(gap >= -1e-9)
        assert np.all(gap <= bound_per_beta / temperature + 1e-9)
        np.testing.assert_allclose(soft.policy.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(soft.sigma, hard.sigma)


def test_reward_gradient_matches_finite_differences_and_occupancy():
    n, m = 25, 3
    R, Q, s_idx, a_idx = random_sa_mdp(11, n, m, successors=3)
    beta_t = 2.0
    weights = np.linspace(0.5, 1.5, n)
    mdp = parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx, weights=weights)
    soft = mdp.solve(method="soft", inverse_temperature=beta_t, tolerance=1e-13)
    order = np.lexsort((a_idx, s_idx))
    Rs, Qs, ss, aa = R[order], Q[order], s_idx[order], a_idx[order]
    h = 1e-4  # central differences: O(h²) error, solver error / h negligible
    for r in range(0, len(Rs), 7):
        up, down = Rs.copy(), Rs.copy()
        up[r] += h
        down[r] -= h
        fu = parasdm.DiscreteMDP(up, Qs, 0.9, ss, aa, weights=weights).solve(
            method="soft", inverse_temperature=beta_t, tolerance=1e-13).free_energy
        fd = parasdm.DiscreteMDP(down, Qs, 0.9, ss, aa, weights=weights).solve(
            method="soft", inverse_temperature=beta_t, tolerance=1e-13).free_energy
        assert soft.reward_gradient[ss[r], aa[r]] == pytest.approx((fu - fd) / (2 * h), abs=1e-6)
    # ∂F/∂R(s,a) = occupancy(s) μ(a|s), occupancy = (I - γ P_μ)^-T w
    P_mu = sp.csr_matrix((soft.policy[ss, aa][:, None] * Qs.toarray()), shape=Qs.shape)
    P = np.zeros((n, n))
    np.add.at(P, ss, P_mu.toarray())
    occupancy = np.linalg.solve((np.eye(n) - 0.9 * P).T, weights)
    np.testing.assert_allclose(soft.reward_gradient, occupancy[:, None] * soft.policy, atol=1e-9)
    assert soft.free_energy == pytest.approx(weights @ soft.v)


def test_bad_inputs_raise_typed_errors():
    n, m = 5, 2
    R, Q, s_idx, a_idx = random_sa_mdp(0, n, m, successors=2)
    with pytest.raises(parasdm.UsageError):
        parasdm.DiscreteMDP(R, Q, 0.9, s_idx)
    with pytest.raises(parasdm.UsageError):
        parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx).solve(method="newton")
    bad = Q.tolil()
    bad[0, 0] = bad[0, 0] + 0.5
    with pytest.raises(parasdm.ModelError, match="sum to"):
        parasdm.DiscreteMDP(R, bad.tocsr(), 0.9, s_idx, a_idx).solve()
    with pytest.raises(parasdm.ModelError):
        parasdm.DiscreteMDP(R, Q, 1.5, s_idx, a_idx).solve()
    with pytest.raises(parasdm.NotConvergedError):
        parasdm.DiscreteMDP(R, Q, 0.99, s_idx, a_idx).solve(method="vi", epsilon=1e-12, max_iter=3)
    with pytest.raises(parasdm.SettingsError):
        parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx).solve(method="soft", inverse_temperature=-1.0)
    # a state with no feasible action
    Rd, Qd = dense_from_sa(R, Q, s_idx, a_idx, n, m)
    Rd[2, :] = -np.inf
    with pytest.raises(parasdm.ModelError, match="state 2"):
        parasdm.DiscreteMDP(Rd, Qd, 0.9).solve()


def _same(a, b):
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert a.num_iter == b.num_iter


def test_the_compiled_arrays_are_kept_between_solves():
    """The constructor compiles the arrays once and every hard solve reuses them (the first
    soft solve compiles its own, once); each result equals that of a fresh object."""
    R, Q, s_idx, a_idx = random_sa_mdp(3, 200, 3, successors=3)
    fresh = lambda: parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx)
    mdp = fresh()
    assert mdp._native.compilations == 1
    for method in ("policy_iteration", "value_iteration", "modified_policy_iteration", "pi"):
        _same(mdp.solve(method=method), fresh().solve(method=method))
    v0 = np.linspace(0.0, 1.0, 200)
    _same(mdp.solve(method="vi", v_init=v0), fresh().solve(method="vi", v_init=v0))
    assert mdp._native.compilations == 1
    for beta in (5.0, 2.0, 5.0):
        kept, new = (m.solve(method="soft", inverse_temperature=beta) for m in (mdp, fresh()))
        _same(kept, new)
        np.testing.assert_array_equal(kept.reward_gradient, new.reward_gradient)
    assert mdp._native.compilations == 2


def test_a_solve_while_another_thread_solves_gets_its_own_compile():
    mdp = parasdm.DiscreteMDP(*_long_instance())
    background, span = [], []

    def run():
        start = time.perf_counter()
        background.append(mdp.solve(method="value_iteration", epsilon=1e-9, parallel=False))
        span.extend([start, time.perf_counter()])

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.05)
    start = time.perf_counter()
    meanwhile = mdp.solve(method="policy_iteration", parallel=False)
    end = time.perf_counter()
    t.join()
    alone = parasdm.DiscreteMDP(*_long_instance())
    _same(meanwhile, alone.solve(method="policy_iteration", parallel=False))
    _same(background[0], alone.solve(method="value_iteration", epsilon=1e-9, parallel=False))
    if span[0] + 0.01 < start and end < span[1]:  # served while the other call was
        assert mdp._native.compilations == 2


def _long_instance():
    R, Q, s_idx, a_idx = random_sa_mdp(1, 1500, 4, successors=4, feasible=1.0)
    return R, Q, 0.999, s_idx, a_idx


def test_policy_matrix_is_built_on_first_access_and_pickles():
    import pickle

    n, m = 30, 3
    R, Q, s_idx, a_idx = random_sa_mdp(11, n, m, successors=3)
    res = parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx).solve()
    assert "P_sigma" not in res and "P_sigma" in dir(res)
    # the rows of Q that the policy picks, found here from the pair indices
    pair = {(s, a): i for i, (s, a) in enumerate(zip(s_idx, a_idx))}
    expected = np.vstack([Q[pair[(s, res.sigma[s])]].toarray() for s in range(n)])
    copy = pickle.loads(pickle.dumps(res))  # before any access: built for the pickle
    for P in (res["P_sigma"], res.P_sigma, copy.P_sigma):
        np.testing.assert_array_equal(P.toarray(), expected)
    assert "P_sigma" in res
