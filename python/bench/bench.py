"""Figures of the Python package (parasdm in one Python process; see python/README.md):

1. ``DiscreteMDP(...).solve("policy_iteration")`` on the peer comparison's instance (bench/,
   ``examples/export_mdp.rs``: 4 actions, 4 successors per row, γ = 0.95) against parasdm's
   own Rust solve of the same model (the ``export_mdp`` binary's re-timing, run from here)
   and against QuantEcon's fastest method, each QuantEcon method in a child process bounded to
   a time budget (``--qe-budget``; a run stopped by it gives a lower bound), the fastest one
   again in this process (its own loop, then alternating with the call); the conversion of
   the inputs (numpy/scipy → the engine's arrays, and the engine's compile, done once by the
   constructor and kept) is reported separately.
2. Sweep throughput: scenarios per second of the bundled UAV network (the t = 0 placement
   annealed, solved at the file's β) on a local 2-process pool and on a 2-worker local Ray
   cluster, the same code.

Build the extension in release first (``cd python && maturin develop --release``) and the
exporter (``cargo build --release --example export_mdp``); then, from the repository root:

    python python/bench/bench.py --states 100000 --repeats 3 --scenarios 20
"""

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import pathlib
import subprocess
import sys
import time
import warnings

import numpy as np
import scipy.sparse as sp

import parasdm

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))
from peers import load  # noqa: E402 (the reader of export_mdp's arrays)


def best(repeats, f):
    """The shortest of `repeats` timed runs of f, and f's last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), out


def mdp_figures(args):
    data_dir = pathlib.Path(args.data)
    directory = data_dir / ("n%d" % args.states)
    env = dict(os.environ, PARASDM_EXPORT_SIZES=str(args.states), PARASDM_EXPORT_DIR=str(data_dir),
               PARASDM_EXPORT_REPEATS=str(args.repeats))
    if not (directory / "header.json").exists():
        subprocess.run([args.exporter], env=dict(env, PARASDM_EXPORT_KEEP_GOING="1"), check=True,
                       capture_output=True)
    header, d = load(str(directory))
    n, rows = header["states"], header["rows"]
    q = sp.csr_matrix((d["prob"], d["succ"], d["ptr"]), shape=(rows, n))
    gamma = header["discount"]

    convert, mdp = best(args.repeats, lambda: parasdm.DiscreteMDP(d["reward"], q, gamma, d["s"], d["a"]))
    compile_s = mdp._native.compile_seconds
    solve = lambda: mdp.solve("policy_iteration", tolerance=1e-9)
    wall, res = best(args.repeats, solve)
    engine = min(best(1, solve)[1]["timings"]["solve"] for _ in range(args.repeats))
    err = float(np.max(np.abs(-res.v - d["v_ref"])))

    out = subprocess.run([args.exporter], env=dict(env, PARASDM_EXPORT_RETIME="1"), check=True,
                         capture_output=True, text=True).stdout
    rust = {r["method"]: r["seconds"] for r in json.loads(out.strip().splitlines()[-1])["parasdm"]}
    rust_pi = rust["parasdm hard PI"]

    print("## DiscreteMDP policy iteration, %d states, %d rows, %d entries (γ = %g)" % (n, rows, q.nnz, gamma))
    print("| what | seconds (best of %d) | ratio |" % args.repeats)
    print("|---|---:|---:|")
    print("| Rust HardSolver, policy iteration (export_mdp re-timing) | %.4f | 1.00 |" % rust_pi)
    print("| DiscreteMDP.solve('policy_iteration'), wall time of the call | %.4f | %.2f× Rust |" % (wall, wall / rust_pi))
    print("|   of which the engine's solve | %.4f | %.2f× Rust |" % (engine, engine / rust_pi))
    print("| DiscreteMDP(R, Q, beta, s, a): conversion of the inputs | %.4f | |" % convert)
    print("|   of which compiling the arrays (once, kept for every solve) | %.4f | |" % compile_s)
    print("max |v - v_ref| = %.2e" % err, flush=True)

    peers = {}
    for method in ("value_iteration", "modified_policy_iteration", "policy_iteration"):
        peers[method] = bounded_peer(str(directory), method, args.qe_budget)
    print("| QuantEcon method | iterations | seconds | converged | ratio to the DiscreteMDP call |")
    print("|---|---:|---:|---|---:|")
    for method, (seconds, iterations, converged) in peers.items():
        print("| %s | %d | %.2f | %s | %s%.1f× |" % (method, iterations, seconds,
              "yes" if converged else "no (stopped: a lower bound)", "" if converged else "≥ ", seconds / wall),
              flush=True)
    fastest = min(peers, key=lambda m: peers[m][0])
    print("QuantEcon's fastest: %s, %s%.1f× the DiscreteMDP call" % (
        fastest, "" if peers[fastest][2] else "≥ ", peers[fastest][0] / wall))
    if not peers[fastest][2]:
        return peers[fastest][0] / wall
    # the fastest method again, in this process: best of as many runs as the budget allows (at
    # most --repeats) in a loop of its own, then the DiscreteMDP call's loop right after it, then
    # the two alternating (each run of either after a run of the other: cold caches)
    rounds = max(1, min(args.repeats, int(args.qe_budget / peers[fastest][0])))
    runs = in_process(str(directory), fastest, solve, rounds, args.repeats)
    print("| in this process | QuantEcon's %s (s) | DiscreteMDP call (s) | ratio |" % fastest)
    print("|---|---:|---:|---:|")
    for name, (qe_s, ours_s) in runs.items():
        print("| %s | %.3f | %.4f | %.1f× |" % (name, qe_s, ours_s, qe_s / ours_s), flush=True)
    return runs


def in_process(directory, method, solve, rounds, repeats):
    """QuantEcon's `method` (to epsilon = 1e-8 unless policy iteration) and `solve` in this
    process: the shortest of `rounds` runs of QuantEcon in a loop of its own and of `repeats`
    calls of `solve` right after it; then the shortest of `rounds` of each run alternately.
    Each QuantEcon run is checked against the reference values."""
    import quantecon as qe
    warnings.simplefilter("ignore")
    header, d = load(directory)
    q = sp.csr_matrix((d["prob"], d["succ"], d["ptr"]), shape=(header["rows"], header["states"]))
    ddp = qe.markov.DiscreteDP(d["reward"], q, header["discount"], d["s"], d["a"])
    kwargs = {} if method == "policy_iteration" else {"epsilon": 1e-8}
    ddp.solve(method=method, max_iter=1, **kwargs)  # numba's JIT, outside the timing

    def peer():
        res = ddp.solve(method=method, **kwargs)
        if np.max(np.abs(-res.v - d["v_ref"])) >= 1e-6:
            raise RuntimeError("QuantEcon's %s missed the reference values" % method)

    own_loops = (best(rounds, peer)[0], best(repeats, solve)[0])
    qe_times, our_times = [], []
    for _ in range(rounds):
        qe_times.append(best(1, peer)[0])
        our_times.append(best(1, solve)[0])
    return {"each in a loop of its own": own_loops,
            "alternating (cold caches)": (min(qe_times), min(our_times))}


def bounded_peer(directory, method, budget):
    """QuantEcon's `method` on the instance in `directory`, in a child process that is stopped
    after about `budget` seconds: one iteration timed first, then as many iterations as the
    budget allows (at most QuantEcon's 100000; VI and MPI to epsilon = 1e-8). Returns
    (seconds, iterations, whether it reached the reference values within 1e-6); a run stopped
    by the budget gives a lower bound on the time to solve (iterations 0: not even one
    iteration finished within the budget)."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    child = context.Process(target=peer_run, args=(directory, method, budget, queue))
    child.start()
    try:
        return queue.get(timeout=budget + 120)  # + loading the arrays and numba's JIT
    except Exception:  # queue.Empty: the budget ran out inside one iteration
        return budget, 0, False
    finally:
        child.terminate()
        child.join()


def peer_run(directory, method, budget, queue):
    """The child of :func:`bounded_peer`."""
    import quantecon as qe
    warnings.simplefilter("ignore")
    header, d = load(directory)
    q = sp.csr_matrix((d["prob"], d["succ"], d["ptr"]), shape=(header["rows"], header["states"]))
    ddp = qe.markov.DiscreteDP(d["reward"], q, header["discount"], d["s"], d["a"])
    tiny = qe.markov.DiscreteDP(np.zeros((2, 1)), np.ones((2, 1, 2)) / 2, 0.5)
    tiny.solve(method=method)  # numba's JIT, outside the timing
    kwargs = {} if method == "policy_iteration" else {"epsilon": 1e-8}
    t = time.perf_counter()
    res = ddp.solve(method=method, max_iter=1, **kwargs)
    one = time.perf_counter() - t
    allowed = min(100000, int(budget / max(one, 1e-9)))
    if allowed > 1:
        t = time.perf_counter()
        res = ddp.solve(method=method, max_iter=allowed, **kwargs)
        seconds = time.perf_counter() - t
    else:
        seconds = one
    converged = bool(np.max(np.abs(-res.v - d["v_ref"])) < 1e-6)  # v_ref: costs, V = -v
    queue.put((seconds, int(res.num_iter), converged))


def sweep_figures(args):
    model = parasdm.load(ROOT / "models" / "uav-network.json")
    beta = model.to_dict()["solver"]["beta"]
    grid = [{"generate.seed": s, "beta": beta} for s in range(1, args.scenarios + 1)]
    parasdm.sweep(model, grid[:2], workers=2)  # warm the file cache, not timed
    t = time.perf_counter()
    local = parasdm.sweep(model, grid, workers=2)  # starts (and stops) its own pool
    local_s = time.perf_counter() - t
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=context,
                                                initializer=parasdm._sweep._init_worker) as pool:
        parasdm.sweep(model, grid[:2], executor=pool)  # workers up, not timed (as for Ray)
        t = time.perf_counter()
        warm = parasdm.sweep(model, grid, executor=pool)
        warm_s = time.perf_counter() - t
    import ray
    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    start_s = time.perf_counter() - t
    parasdm.sweep(model, grid[:2], executor=ray)  # workers up, not timed
    t = time.perf_counter()
    on_ray = parasdm.sweep(model, grid, executor=ray)
    ray_s = time.perf_counter() - t
    ray.shutdown()
    same = all(a[1] == b[1] == c[1] for a, b, c in zip(local, warm, on_ray))
    print("## Sweep throughput, bundled UAV network (40 users, 4 UAVs), %d seeds" % len(grid))
    print("| executor | seconds | scenarios / s |")
    print("|---|---:|---:|")
    print("| local process pool, 2 workers, started by the call | %.2f | %.2f |" % (local_s, len(grid) / local_s))
    print("| local process pool, 2 workers, already running | %.2f | %.2f |" % (warm_s, len(grid) / warm_s))
    print("| Ray, local cluster of 2 CPUs | %.2f | %.2f |" % (ray_s, len(grid) / ray_s))
    print("ray.init: %.2f s; the same results on both: %s" % (start_s, same))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--states", type=int, default=100000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--qe-budget", type=float, default=60.0,
                        help="seconds allowed to each QuantEcon method (stopped runs are lower bounds)")
    parser.add_argument("--scenarios", type=int, default=20)
    parser.add_argument("--data", default=str(ROOT / "bench" / "data"))
    parser.add_argument("--exporter", default=str(pathlib.Path(os.environ.get(
        "CARGO_TARGET_DIR", ROOT / "target")) / "release" / "examples" / "export_mdp"))
    parser.add_argument("--skip", choices=["mdp", "sweep"], action="append", default=[])
    args = parser.parse_args()
    print("load: %s" % (os.getloadavg(),), file=sys.stderr)
    if "mdp" not in args.skip:
        mdp_figures(args)
    if "sweep" not in args.skip:
        sweep_figures(args)
    print("load: %s" % (os.getloadavg(),), file=sys.stderr)


if __name__ == "__main__":
    main()
