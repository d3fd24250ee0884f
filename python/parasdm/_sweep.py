"""Scenario sweeps: one model, a grid of changes, each scenario solved (or simulated) in a
worker process: a local process pool by default, a Ray cluster when given one."""

import concurrent.futures
import copy
import itertools
import multiprocessing
import os

from ._model import Model
from .errors import UsageError

_WORKER_ENV = {"RAYON_NUM_THREADS": "1"}


def scenarios(grid):
    """The scenarios of ``grid``: a list of dicts returned as given, or a dict of lists
    expanded to their cartesian product (in the order of the keys, the last varying
    fastest)."""
    if isinstance(grid, dict):
        keys = list(grid)
        return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]
    return [dict(s) for s in grid]


def apply(model_dict, scenario):
    """A copy of ``model_dict`` with each ``"a.b.c": value`` of ``scenario`` set (missing
    objects on the path are created); keys without a dot are run options, not model fields."""
    d = copy.deepcopy(model_dict)
    for key, value in scenario.items():
        if "." not in key:
            continue
        *path, last = key.split(".")
        target = d
        for part in path:
            target = target.setdefault(part, {})
        target[last] = value
    return d


def run_scenario(model_json, scenario, run):
    """Runs one scenario (in a worker): ``run`` is ``"solve"`` or ``"simulate"``; the
    scenario's keys without a dot are that call's keyword arguments."""
    import json

    base = json.loads(model_json)
    model = Model.from_dict(apply(base, scenario))
    options = {k: v for k, v in scenario.items() if "." not in k}
    if run == "solve":
        return model.solve(**options)
    if run == "simulate":
        return model.simulate(**options)
    raise UsageError("run must be 'solve' or 'simulate', not %r" % (run,))


def _init_worker():
    os.environ.update(_WORKER_ENV)


def _is_ray(executor):
    return getattr(executor, "__name__", None) == "ray" or executor == "ray"


def sweep(model, grid, executor=None, run="solve", workers=None):
    """Runs every scenario of ``grid`` on ``model`` and returns ``[(scenario, result), ...]``
    in grid order.

    ``grid`` is a dict of lists (their cartesian product) or a list of dicts. A key with a dot
    is a field of the model file (``"generate.seed"``, ``"solver.beta"``,
    ``"solver.horizon"``, ``"generate.uavs"``); a key without one is an argument of
    :meth:`Model.solve` or :meth:`Model.simulate` (``"beta"``, ``"horizon"``), chosen by
    ``run``. Each scenario is validated in its worker; the first failure is raised.

    ``executor``: ``None`` runs a local process pool of ``workers`` processes (default: the
    number of CPUs; each runs its solves on one thread); the ``ray`` module (after
    ``ray.init(...)``) runs one Ray task per scenario on the cluster; any
    ``concurrent.futures.Executor`` is used as given.
    """
    if run not in ("solve", "simulate"):
        raise UsageError("run must be 'solve' or 'simulate', not %r" % (run,))
    if not isinstance(model, Model):
        raise UsageError("sweep needs a parasdm.Model (parasdm.load or Model.from_dict)")
    cases = scenarios(grid)
    text = model.to_json()
    if _is_ray(executor):
        import ray

        task = ray.remote(run_scenario).options(runtime_env={"env_vars": dict(_WORKER_ENV)})
        shared = ray.put(text)
        results = ray.get([task.remote(shared, case, run) for case in cases])
    elif executor is None:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
                max_workers=workers or os.cpu_count() or 1, mp_context=context,
                initializer=_init_worker) as pool:
            results = list(pool.map(run_scenario, itertools.repeat(text), cases,
                                    itertools.repeat(run)))
    else:
        futures = [executor.submit(run_scenario, text, case, run) for case in cases]
        results = [f.result() for f in futures]
    return list(zip(cases, results))
