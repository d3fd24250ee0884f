"""Solves the MDPs exported by `examples/export_mdp.rs` with the Python peers and prints the
comparison table (see bench/README.md).

Each peer method runs in a child process with a wall-time limit and an address-space limit, so
a method that cannot cope with a size is reported as such instead of hanging the run. A method
that failed or timed out at one size is skipped at the larger ones.
"""

import argparse
import json
import multiprocessing as mp
import os
import queue as queue_module
import resource
import subprocess
import sys
import time
import warnings

import numpy as np
import scipy.sparse as sp


def load(directory):
    with open(os.path.join(directory, "header.json")) as f:
        header = json.load(f)

    def raw(name, dtype):
        return np.fromfile(os.path.join(directory, name), dtype=np.dtype(dtype).newbyteorder("<"))

    data = {
        "s": raw("s.u32", np.uint32).astype(np.int64),
        "a": raw("a.u32", np.uint32).astype(np.int64),
        "ptr": raw("ptr.u64", np.uint64).astype(np.int64),
        "succ": raw("succ.u32", np.uint32).astype(np.int64),
        "prob": raw("prob.f64", np.float64),
        "reward": raw("reward.f64", np.float64),
        "v_ref": raw("v_ref.f64", np.float64),
    }
    return header, data


def quantecon_run(header, data, method):
    import quantecon as qe

    n, rows = header["states"], header["rows"]
    q = sp.csr_matrix((data["prob"], data["succ"], data["ptr"]), shape=(rows, n))
    ddp = qe.markov.DiscreteDP(data["reward"], q, header["discount"], data["s"], data["a"])
    kwargs = {"max_iter": 100000}
    if method != "policy_iteration":
        kwargs["epsilon"] = 1e-8
    # warm numba's JIT on a two-state problem, so the timing is of the solve alone
    tiny = qe.markov.DiscreteDP(np.zeros((2, 1)), np.ones((2, 1, 2)) / 2, 0.5)
    tiny.solve(method=method)
    t = time.perf_counter()
    res = ddp.solve(method=method, **kwargs)
    seconds = time.perf_counter() - t
    return seconds, int(res.num_iter), -np.asarray(res.v)


def mdptoolbox_run(header, data, method):
    import mdptoolbox.mdp as mdp

    n, actions = header["states"], header["actions"]
    # every state has every action (the terminal state as self-loops): split rows by action
    transitions, reward = [], np.zeros((n, actions))
    for a in range(actions):
        rows = np.nonzero(data["a"] == a)[0]
        order = np.argsort(data["s"][rows], kind="stable")
        rows = rows[order]
        assert np.array_equal(data["s"][rows], np.arange(n)), "every state needs action %d" % a
        starts, ends = data["ptr"][rows], data["ptr"][rows + 1]
        lengths = ends - starts
        idx = np.concatenate([np.arange(b, e) for b, e in zip(starts, ends)])
        indptr = np.concatenate([[0], np.cumsum(lengths)])
        transitions.append(sp.csr_matrix((data["prob"][idx], data["succ"][idx], indptr), shape=(n, n)))
        reward[:, a] = data["reward"][rows]
    t = time.perf_counter()
    if method == "value_iteration":
        solver = mdp.ValueIteration(transitions, reward, header["discount"], epsilon=1e-8, max_iter=100000)
    else:
        solver = mdp.PolicyIteration(transitions, reward, header["discount"], eval_type=0, max_iter=100000)
    solver.run()
    seconds = time.perf_counter() - t
    return seconds, int(solver.iter), -np.asarray(solver.V)


PEERS = [
    ("quantecon VI", quantecon_run, "value_iteration"),
    ("quantecon PI", quantecon_run, "policy_iteration"),
    ("quantecon MPI", quantecon_run, "modified_policy_iteration"),
    ("mdptoolbox VI", mdptoolbox_run, "value_iteration"),
    ("mdptoolbox PI", mdptoolbox_run, "policy_iteration"),
]


def child(directory, index, memory_bytes, repeats, queue):
    """Runs peer method `index` `repeats` times, putting each run's outcome on `queue`."""
    warnings.simplefilter("ignore")
    try:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        header, data = load(directory)
        _, run, method = PEERS[index]
        for _ in range(max(1, repeats)):
            seconds, iterations, values = run(header, data, method)
            diff = float(np.max(np.abs(values - data["v_ref"])))
            queue.put(("ok", seconds, iterations, diff))
    except MemoryError:
        queue.put(("error", "out of memory (limit %.0f GB)" % (memory_bytes / 2**30),))
    except Exception as e:  # reported in the table
        queue.put(("error", "%s: %s" % (type(e).__name__, str(e).splitlines()[0][:80] if str(e) else "")))


def next_outcome(queue, p, timeout):
    """The next outcome child `p` puts on `queue`, or why none came within `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return queue.get(timeout=1.0)
        except queue_module.Empty:
            if not p.is_alive():
                try:
                    return queue.get(timeout=1.0)
                except queue_module.Empty:
                    return ("error", "crashed (exit code %s; likely out of memory)" % p.exitcode)
            if time.monotonic() >= deadline:
                return ("error", "timed out after %d s" % timeout)


def run_peer(directory, index, timeout, memory_bytes, repeats):
    """The fastest of `repeats` runs of peer method `index`, each allowed `timeout` seconds
    (a run that times out ends the method; the runs before it still count)."""
    queue = mp.Queue()
    p = mp.Process(target=child, args=(directory, index, memory_bytes, repeats, queue))
    p.start()
    best = None
    for _ in range(max(1, repeats)):
        outcome = next_outcome(queue, p, timeout)
        if outcome[0] != "ok":
            best = best or outcome
            break
        if best is None or outcome[1] < best[1]:
            best = outcome
    if p.is_alive():
        p.kill()
    p.join()
    return best


def retime(binary, data, n, repeats):
    """parasdm's runs on the exported model with `n` states, timed again by `binary`."""
    env = dict(os.environ, PARASDM_EXPORT_RETIME="1", PARASDM_EXPORT_SIZES=str(n),
               PARASDM_EXPORT_DIR=data, PARASDM_EXPORT_REPEATS=str(repeats))
    out = subprocess.run([binary], env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["parasdm"]


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "data"))
    parser.add_argument("--sizes", default="1000,10000,100000,1000000")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per run of a peer method")
    parser.add_argument("--memory-gb", type=float, default=8.0, help="address-space cap per peer method")
    parser.add_argument("--markdown", help="also write the table as markdown to this file")
    parser.add_argument("--repeats", type=int, default=1,
                        help="runs per method and round; the table gives the shortest")
    parser.add_argument("--rounds", type=int, default=1,
                        help="rounds of parasdm's and the peers' runs, interleaved (needs --retime)")
    parser.add_argument("--retime", help="the export_mdp binary, to re-time parasdm in later rounds")
    args = parser.parse_args()
    if args.rounds > 1 and not args.retime:
        parser.error("--rounds > 1 needs --retime")

    memory = int(args.memory_gb * 2**30)
    given_up = {}
    lines = []
    runs = max(1, args.repeats) * max(1, args.rounds)
    header_line = ("| states | method | wall time (s, best of %d) | iterations | max abs(V - V_ref) | time / fastest peer |"
                   % runs)
    lines.append(header_line)
    lines.append("|---:|---|---:|---:|---:|---:|")
    print(header_line)
    sys.stdout.flush()
    for n in [int(x) for x in args.sizes.split(",")]:
        directory = os.path.join(args.data, "n%d" % n)
        if not os.path.exists(os.path.join(directory, "header.json")):
            print("| %d | (not exported) | | | | |" % n)
            continue
        with open(os.path.join(directory, "header.json")) as f:
            header = json.load(f)
        # round 0: parasdm's timings from the export, then the peers; later rounds re-time
        # both, alternating which goes first, and every method keeps its best round
        best = {}
        order = []

        def record(name, outcome, peer):
            if name not in best:
                order.append(name)
                best[name] = (outcome, peer)
            elif outcome[0] == "ok" and (best[name][0][0] != "ok" or outcome[1] < best[name][0][1]):
                best[name] = (outcome, peer)

        def parasdm_round(runs):
            for r in runs:
                if r.get("error"):
                    record(r["method"], ("error", "failed: %s" % r["error"]), False)
                else:
                    record(r["method"], ("ok", r["seconds"], r["iterations"], r["max_abs_diff"]), False)

        def peers_round():
            for index, (name, _, _) in enumerate(PEERS):
                if name in given_up:
                    record(name, ("error", "skipped: %s" % given_up[name]), True)
                    continue
                outcome = run_peer(directory, index, args.timeout, memory, args.repeats)
                if outcome[0] != "ok":
                    given_up[name] = "%s at %d states" % (outcome[1], n)
                record(name, outcome, True)

        for round_index in range(max(1, args.rounds)):
            if round_index == 0:
                parasdm_round(header["parasdm"])
                peers_round()
                continue
            steps = [lambda: parasdm_round(retime(args.retime, args.data, n, args.repeats)), peers_round]
            for step in (steps if round_index % 2 == 0 else steps[::-1]):
                step()
        results = [(name, best[name][0], best[name][1]) for name in order]
        peer_times = [o[1] for _, o, peer in results if peer and o[0] == "ok"]
        fastest = min(peer_times) if peer_times else None
        for name, o, _ in results:
            if o[0] == "ok":
                ratio = "%.3g" % (o[1] / fastest) if fastest else "n/a"
                line = "| %d | %s | %.4g | %d | %.2e | %s |" % (n, name, o[1], o[2], o[3], ratio)
            else:
                line = "| %d | %s | %s | | | |" % (n, name, o[1])
            lines.append(line)
            print(line)
            sys.stdout.flush()
        ours = [r[1][1] for r in results if not r[2] and r[1][0] == "ok"]
        if fastest and ours:
            best = min(ours)
            summary = "fastest peer %.4g s, fastest parasdm %.4g s: speed-up %.2f×" % (fastest, best, fastest / best)
        else:
            summary = "no peer method ran"
        lines.append("| %d | **%s** | | | | |" % (n, summary))
        print(lines[-1])
        sys.stdout.flush()
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    mp.set_start_method("fork")
    main()
