"""Scenario sweeps on a local process pool and on a local Ray cluster: the same results as
solving each scenario in this process."""

import pytest

import parasdm
from conftest import ROOT

GRID = {"generate.seed": [1, 2, 3], "beta": [2.0, 4.0]}


def small_network():
    d = parasdm.load(ROOT / "models" / "uav-network.json").to_dict()
    d["generate"]["users"] = 10
    d["generate"]["uavs"] = 2
    d["placement"] = "spread"
    return d


def expected(d):
    out = []
    for case in parasdm._sweep.scenarios(GRID):
        model = parasdm.Model.from_dict(parasdm._sweep.apply(d, case))
        out.append((case, model.solve(beta=case["beta"])))
    return out


def test_scenarios_expand_a_grid():
    cases = parasdm._sweep.scenarios(GRID)
    assert cases == [{"generate.seed": s, "beta": b} for s in (1, 2, 3) for b in (2.0, 4.0)]
    assert parasdm._sweep.scenarios([{"beta": 1.0}]) == [{"beta": 1.0}]


def test_local_pool_sweep_matches_serial_solves():
    d = small_network()
    model = parasdm.Model.from_dict(d)
    got = parasdm.sweep(model, GRID, workers=2)
    assert got == expected(d)
    costs = {case["generate.seed"]: r.hard_cost for case, r in got}
    assert len(set(costs.values())) > 1  # the seeds are different scenarios


def test_ray_sweep_matches_serial_solves():
    ray = pytest.importorskip("ray")
    d = small_network()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        got = parasdm.sweep(parasdm.Model.from_dict(d), GRID, executor=ray)
    finally:
        ray.shutdown()
    assert got == expected(d)


def test_bad_scenario_raises_in_the_caller():
    model = parasdm.Model.from_dict(small_network())
    with pytest.raises(parasdm.ModelError):
        parasdm.sweep(model, {"generate.users": [0]}, workers=1)
    with pytest.raises(parasdm.UsageError):
        parasdm.sweep(model, GRID, run="anneal")
