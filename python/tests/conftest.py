"""Shared fixtures: seeded random MDPs in QuantEcon's forms, the repository's paths."""

import os
import pathlib
import shutil

import numpy as np
import pytest
import scipy.sparse as sp

ROOT = pathlib.Path(__file__).resolve().parents[2]
MODELS = sorted((ROOT / "models").glob("*.json"))


def random_sa_mdp(seed, n, m, successors, feasible=0.7):
    """A random MDP in state–action-pair form: every state keeps at least one action, each
    row has up to `successors` successors with Dirichlet probabilities; rows shuffled."""
    rng = np.random.default_rng(seed)
    s_idx, a_idx = [], []
    for s in range(n):
        actions = [a for a in range(m) if rng.random() < feasible] or [int(rng.integers(m))]
        s_idx += [s] * len(actions)
        a_idx += actions
    s_idx, a_idx = np.array(s_idx), np.array(a_idx)
    rows = len(s_idx)
    indptr, indices, data = [0], [], []
    for _ in range(rows):
        k = int(rng.integers(1, successors + 1))
        succ = rng.choice(n, size=k, replace=False)
        indices += list(succ)
        data += list(rng.dirichlet(np.ones(k)))
        indptr.append(len(indices))
    Q = sp.csr_matrix((data, indices, indptr), shape=(rows, n))
    R = rng.normal(size=rows)
    perm = rng.permutation(rows)
    return R[perm], Q[perm], s_idx[perm], a_idx[perm]


def dense_from_sa(R, Q, s_idx, a_idx, n, m):
    """The dense (n, m) / (n, m, n) form of a state–action-pair MDP (-inf: infeasible)."""
    Rd = np.full((n, m), -np.inf)
    Qd = np.zeros((n, m, n))
    Rd[s_idx, a_idx] = R
    Qd[s_idx, a_idx] = Q.toarray()
    return Rd, Qd


@pytest.fixture(scope="session")
def cli():
    """The `parasdm` binary: PARASDM_CLI, else the test-profile build of scripts/test.sh."""
    path = os.environ.get("PARASDM_CLI")
    if path and os.path.exists(path):
        return path
    target = os.environ.get("CARGO_TARGET_DIR", str(ROOT / "target"))
    for profile in ("debug", "release"):
        candidate = os.path.join(target, profile, "parasdm")
        if os.path.exists(candidate):
            return candidate
    found = shutil.which("parasdm")
    if found:
        return found
    pytest.fail("no parasdm binary: build it with `cargo build` or set PARASDM_CLI")
