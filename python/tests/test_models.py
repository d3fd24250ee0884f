"""Model files from Python: every bundled model loads and solves with the command line's
numbers (`.to_dict()` against the JSON of the `parasdm` binary run on the same file),
errors with their JSON paths, gradients against finite differences."""

import json
import subprocess

import numpy as np
import pytest

import parasdm
from conftest import MODELS, ROOT

# Solved at one β (no annealing) to keep the suite quick; the annealed route is checked on
# the small relay chain below.
FAST_BETA = 3.0


def cli_json(cli, *args):
    out = subprocess.run([cli, *map(str, args)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_bundled_model_solves_as_the_cli(cli, path):
    model = parasdm.load(path)
    assert model.name == json.loads(path.read_text()).get("name")
    result = model.solve(beta=FAST_BETA)
    assert result.to_dict() == cli_json(cli, "solve", path, "--beta", FAST_BETA)
    assert result.value.shape == (len(result.states),)
    assert np.isfinite(result.free_energy)


def test_annealed_solve_is_the_cli_one(cli):
    path = ROOT / "models" / "relay-chain.json"
    model = parasdm.load(path)
    result = model.anneal()
    assert result.to_dict() == cli_json(cli, "solve", path, "--quiet")
    assert result.to_dict()["anneal_log"]
    # the same without annealing needs a β; a model without manipulable parameters has
    # nothing to anneal
    d = model.to_dict()
    for state in d["states"]:
        state.pop("role", None)
    with pytest.raises(parasdm.UsageError):
        parasdm.Model.from_dict(d).anneal()


def without_wall_times(report):
    """A simulation report without the steps' measured `wall_time` (the one field that
    differs between two runs)."""
    for step in report["steps"]:
        assert step.pop("wall_time") >= 0
    return report


def test_simulation_is_the_cli_one(cli):
    path = ROOT / "models" / "uav-network.json"
    result = parasdm.load(path).simulate(horizon=0.2)
    cli_report = cli_json(cli, "simulate", path, "--horizon", 0.2, "--quiet")
    assert without_wall_times(result.to_dict()) == without_wall_times(cli_report)
    assert result.t[0] >= 0 and result.t[-1] == pytest.approx(0.2)
    assert result.free_energy.shape == result.t.shape


def test_a_tabular_model_simulates_as_the_cli_does(cli):
    path = ROOT / "models" / "uav-rain.json"
    result = parasdm.load(path).simulate(horizon=1.5)
    cli_report = cli_json(cli, "simulate", path, "--horizon", 1.5, "--quiet")
    assert without_wall_times(result.to_dict()) == without_wall_times(cli_report)
    assert [d["name"] for d in result.frames[-1]["environment"]] == ["rain"]
    still = json.loads(path.read_text())
    for block in still["states"] + still["environment"]:
        block.pop("dynamics", None)
        block.pop("role", None)
    with pytest.raises(parasdm.ModelError) as info:
        parasdm.Model.from_dict(still).simulate()
    assert "nothing moves" in str(info.value)


def test_from_dict_roundtrips_and_matches_load():
    path = ROOT / "models" / "relay-chain.json"
    loaded = parasdm.load(path)
    built = parasdm.Model.from_dict(json.loads(path.read_text()))
    assert built == loaded
    assert parasdm.Model.from_dict(built.to_dict()) == built
    assert built.solve(beta=2.0) == loaded.solve(beta=2.0)


def test_gradient_matches_finite_differences():
    d = json.loads((ROOT / "models" / "relay-chain.json").read_text())
    model = parasdm.Model.from_dict(d)
    theta = model.parameters()
    blocks = np.concatenate([s["parameters"] for s in d["states"]])
    np.testing.assert_array_equal(theta, blocks)  # states' blocks in file order
    beta = 2.0
    g = model.gradient(beta=beta)
    assert g.shape == theta.shape and np.any(g != 0)
    h = 1e-5
    for i, state in enumerate(d["states"]):
        for j in range(len(state["parameters"])):
            k = 2 * i + j
            shifted = []
            for step in (h, -h):
                e = json.loads(json.dumps(d))
                e["states"][i]["parameters"][j] += step
                shifted.append(parasdm.Model.from_dict(e).solve(beta=beta, tolerance=1e-13).free_energy)
            assert g[k] == pytest.approx((shifted[0] - shifted[1]) / (2 * h), abs=1e-6)
    # the report's gradient of the manipulable blocks is the same adjoint
    report = model.solve(beta=beta).gradient
    np.testing.assert_allclose(report["relay-1"], g[2:4], atol=1e-12)


def test_bad_file_lists_every_problem_with_its_path(tmp_path):
    d = json.loads((ROOT / "models" / "relay-chain.json").read_text())
    d["discount"] = 1.5
    first = d["transitions"][0]
    first["to"][0]["prob"] = -0.25
    with pytest.raises(parasdm.ModelError) as info:
        parasdm.Model.from_dict(d)
    paths = [p["path"] for p in info.value.problems]
    assert "discount" in paths
    assert any(p.startswith("transitions[0].to[0]") for p in paths)
    assert len(info.value.problems) >= 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "parasdm/1", "kind": "tabular",\n "states": [}')
    with pytest.raises(parasdm.ModelError) as info:
        parasdm.load(bad)
    assert info.value.problems[0]["line"] == 2
    with pytest.raises(FileNotFoundError):
        parasdm.load(tmp_path / "missing.json")


def test_solver_failures_are_typed():
    model = parasdm.load(ROOT / "models" / "relay-chain.json")
    with pytest.raises(parasdm.SettingsError):
        model.solve(beta=-1.0)
    lossy = parasdm.load(ROOT / "models" / "lossy-relay.json")  # cycles: no exact route
    with pytest.raises(parasdm.NotConvergedError):
        lossy.solve(beta=50.0, method="value_iteration", max_iterations=1, tolerance=1e-14)
    with pytest.raises(parasdm.UsageError):
        model.solve(beta=1.0, method="newton")
    with pytest.raises(parasdm.UsageError):
        parasdm.load(ROOT / "models" / "small-cells-100.json").simulate()


def test_a_model_compiles_once_and_equals_a_fresh_one():
    """A `placement: anneal` network is compiled (its placement annealed) by the first call
    that needs it and kept: later solves, gradients and simulations reuse it, and each
    result equals that of a model loaded afresh for that one call."""
    path = ROOT / "models" / "uav-network.json"
    model = parasdm.load(path)
    assert model._native.compilations == 0  # validated unplaced, like `parasdm validate`
    first = model.solve(beta=FAST_BETA)
    assert model._native.compilations == 1
    assert model.solve(beta=FAST_BETA) == first
    gradient = model.gradient(beta=FAST_BETA)
    simulation = model.simulate(horizon=0.05)
    np.testing.assert_array_equal(model.parameters(), parasdm.load(path).parameters())
    assert model._native.compilations == 1
    assert parasdm.load(path).solve(beta=FAST_BETA) == first
    np.testing.assert_array_equal(parasdm.load(path).gradient(beta=FAST_BETA), gradient)
    assert without_wall_times(parasdm.load(path).simulate(horizon=0.05).to_dict()) == \
        without_wall_times(simulation.to_dict())
    # a model without placement annealing is compiled by its validation, once
    chain = parasdm.load(ROOT / "models" / "relay-chain.json")
    assert chain._native.compilations == 1
    chain.solve(beta=2.0), chain.anneal(), chain.gradient()
    assert chain._native.compilations == 1
