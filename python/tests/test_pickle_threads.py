"""Pickling of models and results, and the GIL released during solves."""

import os
import pickle
import threading
import time

import numpy as np

import parasdm
from conftest import ROOT, random_sa_mdp


def test_models_and_results_pickle():
    model = parasdm.load(ROOT / "models" / "lossy-relay.json")
    again = pickle.loads(pickle.dumps(model))
    assert again == model and again.name == model.name
    result = model.solve(beta=2.0)
    copy = pickle.loads(pickle.dumps(result))
    assert copy == result and copy.to_dict() == result.to_dict()
    np.testing.assert_array_equal(copy.value, result.value)
    sim = parasdm.load(ROOT / "models" / "uav-network.json").simulate(horizon=0.1)
    assert pickle.loads(pickle.dumps(sim)).to_dict() == sim.to_dict()


def test_discrete_mdp_and_its_results_pickle():
    R, Q, s_idx, a_idx = random_sa_mdp(5, 30, 3, successors=3)
    mdp = parasdm.DiscreteMDP(R, Q, 0.9, s_idx, a_idx, weights=np.arange(30.0))
    again = pickle.loads(pickle.dumps(mdp))
    a = mdp.solve(method="soft", inverse_temperature=5.0)
    b = pickle.loads(pickle.dumps(again.solve(method="soft", inverse_temperature=5.0)))
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.reward_gradient, b.reward_gradient)
    assert b.num_iter == a.num_iter and (b.P_sigma != a.P_sigma).nnz == 0


def _instance(gamma):
    # small enough to stay in cache: the solves are bound by arithmetic, not memory
    R, Q, s_idx, a_idx = random_sa_mdp(1, 1500, 4, successors=4, feasible=1.0)
    return parasdm.DiscreteMDP(R, Q, gamma, s_idx, a_idx)


def _solve(mdp, repeats):
    # single-threaded soft solves (no rayon), so that each thread needs one core
    for _ in range(repeats):
        mdp.solve(method="soft", inverse_temperature=20.0, parallel=False)


def test_python_runs_during_a_solve():
    """With the GIL held, no other Python thread could run while the solve is in the engine:
    the main thread ticks during one long call (value iteration at discount 0.999)."""
    mdp = _instance(0.999)
    span = []

    def background():
        start = time.perf_counter()
        mdp.solve(method="value_iteration", epsilon=1e-9, parallel=False)
        span.extend([start, time.perf_counter()])

    ticks = []
    t = threading.Thread(target=background)
    t.start()
    while t.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.002)
    t.join()
    start, end = span
    inside = [x for x in ticks if start < x < end]
    assert end - start > 0.1, "the solve is too short to tell (%.3f s)" % (end - start)
    assert len(inside) >= 5, "%d ticks during a %.2f s solve" % (len(inside), end - start)


def test_two_threads_take_about_one_solve_time():
    """Two threads solving at once against the same solves in a row, in this test. The
    machine's scheduler shares the CPU by process group: when other work keeps both cores
    busy, two threads get no more than one, so the bound is asserted only while the load
    average leaves a core free (else the figures are printed)."""
    mdp = _instance(0.95)
    start = time.perf_counter()
    _solve(mdp, 1)
    repeats = max(1, int(0.4 / (time.perf_counter() - start)))
    load = os.getloadavg()[0]
    start = time.perf_counter()
    _solve(mdp, 2 * repeats)
    serial = time.perf_counter() - start
    threads = [threading.Thread(target=_solve, args=(mdp, repeats)) for _ in range(2)]
    start = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    concurrent = time.perf_counter() - start
    load = max(load, os.getloadavg()[0])
    print("serial %.3f s, two threads %.3f s (ratio %.2f), load %.1f"
          % (serial, concurrent, concurrent / serial, load))
    if (os.cpu_count() or 1) >= 2 and load <= (os.cpu_count() or 1) - 1:
        assert concurrent < 0.85 * serial
