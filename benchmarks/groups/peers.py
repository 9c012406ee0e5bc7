"""Row 4b, against peer libraries (``make bench-peers`` builds their Python): imitation's MCE IRL."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import PAPER_GOALS, grid_reirl_instances
from benchmarks.process import REPO_DIR
from jaxal import config
from jaxal.core import mce, mdp, tabular

IMITATION_PYTHON_ENV = "JAXAL_IMITATION_PYTHON"  # a Python with imitation 1.0.1 and torch (not a jaxal dependency)
PEER_ITERS = 100  # a fixed iteration count for both sides of mce_vs_imitation (no stopping rule on either)


def bench_peers(b: Bench) -> None:
    """The rows against peer libraries (``make bench-peers`` builds their Python): ``mce_vs_imitation``."""
    s, _, f64 = grid_reirl_instances(b)
    ns, _, _ = mdp.grid_next_state(tuple(s.domain.agent_shape))
    _mce_vs_imitation(b, ns, np.asarray(np.asarray(f64[3], np.float32), np.float64), s)


def _mce_vs_imitation(b: Bench, ns: np.ndarray, f_hat: np.ndarray, s: config.Settings) -> None:
    """imitation 1.0.1's MCEIRL and mce_occupancy_measures (reference/imitation_peer.py, in the Python of
    ``JAXAL_IMITATION_PYTHON``) on the same MDP, one-hot features and demonstration occupancy."""
    peer = os.environ.get(IMITATION_PYTHON_ENV)
    what = (f"imitation 1.0.1 MCEIRL vs jaxal MCE IRL, {PEER_ITERS} SGD iterations each, grid {ns.shape[0]} states, "
            f"H = {s.domain.horizon}, gamma = {s.reirl.gamma:g}, the same demonstration occupancy (Optimal, goal "
            f"{PAPER_GOALS[1]})")
    if not peer:
        b.skip("mce_vs_imitation", f"{IMITATION_PYTHON_ENV} is not set (a Python with imitation and torch: "
                                   "`make bench-peers` builds one and runs this row)", what)
        return
    H, gamma, lr = s.domain.horizon, float(s.reirl.gamma), float(s.irl.mce_learning_rate)
    S, A = ns.shape
    T = np.zeros((S, A, S))
    T[np.arange(S)[:, None], np.arange(A)[None, :], ns] = 1.0
    d0 = np.full(S, 1.0 / S)
    theta_check = np.random.default_rng(2).normal(size=S)
    model = mce.TabularModel(tabular.deterministic(ns), None)
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.json")
        # imitation's horizon h counts h + 1 states: h = H - 1 counts jaxal's H.
        np.savez(inp, transition=T, d0=d0, demo_om=f_hat, gamma=gamma, horizon=H - 1, n_iters=PEER_ITERS, lr=lr,
                 theta_check=theta_check)
        script = os.path.join(REPO_DIR, "reference", "imitation_peer.py")
        proc = subprocess.run([peer, script, inp, out], capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            b.skip("mce_vs_imitation", f"the peer failed: {proc.stderr.strip().splitlines()[-1:]}", what)
            return
        with open(out) as fh:
            got = json.load(fh)
    # Forward pass at one reward: sum_{t < H - 1} gamma^t D_t of imitation's horizon H - 1 (its D has H rows; the
    # last, reached by its uniform final action, is left out) against jaxal's over H - 1 states.
    D = np.asarray(got["D"])
    peer_vis = (gamma ** np.arange(H - 1)) @ D[: H - 1]
    _, log_pi = mce.soft_value_iteration(model, jnp.asarray(theta_check, jnp.float32), jnp.float32(gamma), H - 1)
    ours_vis = np.asarray(mce.visitation(model, log_pi, jnp.float32(gamma)), np.float64)
    fwd = float(np.max(np.abs(ours_vis - peer_vis)) / np.max(np.abs(peer_vis)))
    static = mce.MCEStatic(H, PEER_ITERS, 1e-30, "sgd", "none")
    hyper = mce.MCEHyper(jnp.float32(0.0), jnp.float32(lr))
    f32 = jnp.asarray(f_hat, jnp.float32)
    fn = jax.jit(lambda f: mce.mce_irl(f, model, jnp.float32(gamma), hyper, static)).lower(f32).compile()
    times = alternate({"ours": lambda: fn(f32)}, b.plan.runs)
    theta = np.asarray(fn(f32).theta, np.float64)
    peer_r = np.asarray(got["reward"])
    a, c = theta - theta.mean(), peer_r - peer_r.mean()
    corr = float(a @ c / np.sqrt((a @ a) * (c @ c)))
    rel = float(np.max(np.abs(a - c)) / np.max(np.abs(c)))
    b.add("mce_vs_imitation", med(times["ours"]), "imitation 1.0.1 mce_irl.MCEIRL (NumPy + torch, CPU)",
          got["train_s"], runs=b.plan.runs, what=what,
          note=f"forward pass (soft VI + occupancy, the aligned convention) max rel diff {fwd:.2g}; centred rewards "
               f"after {PEER_ITERS} iterations: correlation {corr:.4f}, max|diff| / max|R| = {rel:.2g}, argmax "
               f"{'equal' if np.argmax(theta) == np.argmax(peer_r) else 'different'} (imitation's training leaves "
               f"the discount out of its soft value iteration and takes its last action uniformly: not the same "
               f"objective); imitation {1e3 * got['train_s'] / PEER_ITERS:.3g} ms per iteration",
          forward_rel=fwd, reward_corr=corr, reward_rel=rel)
