"""The 3D -> 2D grid experiment (paper sec. IV-A; docs/design.md 4.1) in sequential float64 NumPy.

One repetition and one goal condition at a time, written as a researcher would: Algorithm 1 with LSCDE
(lscde_ref), the onehot feature expectation (docs/design.md 3.2), REIRL (reirl_ref) and value iteration (mdp_ref).
This is the statistical cross-check of jaxal's batched experiment (random streams differ, so compare means
against sds) and the baseline that the benchmark times. Run ``python -m reference.grid_ref --reps 20`` from
the repository root for Table I.

Time it with ``OPENBLAS_NUM_THREADS=1``: the matrices are small (100 x 100 solves, 1000 x 225 products); on
a loaded 2-core machine multi-threaded OpenBLAS made the LSCDE cross-validation 5-30x slower and erratic
(0.2 s single-threaded against 1-11 s).
"""

from __future__ import annotations

import argparse
import functools
import time
from dataclasses import dataclass, field

import numpy as np

from . import lscde_ref, mdp_ref, reirl_ref

AGENT_SHAPE = (15, 15)
EXPERT_SHAPE = (15, 15, 15)
GOALS = ((7, 7, 7), (12, 12, 3), (12, 12, 12))
METHODS = ("Proposed", "Proposed (density)", "LinearRegression", "Optimal", "Random")


@dataclass(frozen=True)
class Settings:
    """The paper's settings and the decided ones (sec. IV-A; docs/design.md 3.1-3.5, 4.1)."""

    gamma: float = 0.98
    epsilon: float = 0.05
    horizon: int = 50
    n_demos: int = 30
    n_samples: int = 1000  # REIRL's uniform-random-policy trajectories
    max_kernels: int = 100  # b = min(100, n_c)
    n_folds: int = 5
    sigma_grid: tuple = field(default_factory=lambda: tuple(np.logspace(-1.5, 1.5, 9)))
    lambda_grid: tuple = field(default_factory=lambda: tuple(np.logspace(-3, 1, 9)))
    mask_heldout_centres: bool = False
    reirl_step: float = 1.0
    reirl_iters: int = 1000
    reirl_backtracks: int = 12
    vi_sweeps: int = 1000
    tie_rtol: float = 1e-5


@functools.cache
def _grid(shape: tuple) -> tuple[np.ndarray, int, np.ndarray]:
    next_state, stay = mdp_ref.grid_next_state(shape)
    return next_state, stay, mdp_ref.grid_coords(shape).astype(np.float64)


@functools.cache
def _optimal_ties(shape: tuple, goal: tuple, gamma: float, n_sweeps: int, rtol: float) -> np.ndarray:
    """Tied optimal actions [S, A] for reward 1 at goal; depends on the goal only, so cached per goal."""
    next_state, _, _ = _grid(shape)
    r = mdp_ref.onehot_reward(next_state.shape[0], mdp_ref.grid_index(shape, goal))
    V = mdp_ref.value_iteration(next_state, r, gamma, n_sweeps)
    return mdp_ref.tied_actions(next_state, V, rtol)


def rollout(rng: np.random.Generator, next_state, starts, horizon: int, tied=None) -> np.ndarray:
    """States [M, horizon], s_0 = start; each action uniform among tied[s] (all actions if tied is None)."""
    M = len(starts)
    A = next_state.shape[1]
    states = np.empty((M, horizon), dtype=np.int64)
    s = np.asarray(starts, dtype=np.int64)
    for t in range(horizon):
        states[:, t] = s
        if tied is None:
            a = rng.integers(A, size=M)
        else:
            # argmax of uniform keys over the allowed actions is a uniform choice among them
            keys = np.where(tied[s], rng.random((M, A)), -1.0)
            a = np.argmax(keys, axis=1)
        s = next_state[s, a]
    return states


def discounted_counts(states, n_states: int, gamma: float) -> np.ndarray:
    """Per trajectory sum_t gamma^t onehot(s_t), [M, n_states] (docs/design.md 3.2-3.3, unnormalised)."""
    M, H = states.shape
    out = np.zeros((M, n_states))
    np.add.at(out, (np.repeat(np.arange(M), H), states.ravel()), np.tile(gamma ** np.arange(H), M))
    return out


def nearest_agent_state(y) -> np.ndarray:
    """Index of the agent state nearest to each y [n, 2]: round each coordinate onto 1..15."""
    c = np.clip(np.rint(y), 1, np.array(AGENT_SHAPE)).astype(np.int64)
    return mdp_ref.grid_index(AGENT_SHAPE, c)


def _f_hat_from_states(idx, gamma: float, M: int, H: int) -> np.ndarray:
    """f_hat = (1/M) sum_m sum_t gamma^t onehot(idx[m, t]) for agent-state indices [M, H]."""
    S = int(np.prod(AGENT_SHAPE))
    return discounted_counts(idx.reshape(M, H), S, gamma).mean(axis=0)


def paired_samples(rng: np.random.Generator, n_paired: int) -> tuple[np.ndarray, np.ndarray]:
    """y^c uniform over agent states (with replacement), x^c = (y^c, z), z uniform on 1..15 (docs/design.md 4.1)."""
    _, _, agent_coords = _grid(AGENT_SHAPE)
    y = agent_coords[rng.integers(agent_coords.shape[0], size=n_paired)]
    z = rng.integers(1, EXPERT_SHAPE[2] + 1, size=n_paired).astype(np.float64)
    return np.column_stack([y, z]), y


def prepare_repetition(
    rng: np.random.Generator, n_paired: int = 100, settings: Settings | None = None
) -> dict:
    """What one repetition shares across goals: paired samples, LSCDE fit, REIRL's sample matrix F."""
    st = settings or Settings()
    x, y = paired_samples(rng, n_paired)
    b = min(st.max_kernels, n_paired)
    centre_idx = rng.choice(n_paired, size=b, replace=False)
    fold_ids = np.arange(n_paired) % st.n_folds
    t0 = time.perf_counter()
    model = lscde_ref.fit_cv(
        x, y, fold_ids, centre_idx, st.sigma_grid, st.lambda_grid, st.n_folds, st.mask_heldout_centres
    )
    t_lscde = time.perf_counter() - t0
    coef, *_ = np.linalg.lstsq(np.column_stack([x, np.ones(n_paired)]), y, rcond=None)

    next_state, _, _ = _grid(AGENT_SHAPE)
    S = next_state.shape[0]
    starts = rng.integers(S, size=st.n_samples)
    F = discounted_counts(rollout(rng, next_state, starts, st.horizon), S, st.gamma)
    return dict(x=x, y=y, lscde=model, linreg=coef, F=F, t_lscde=t_lscde)


def feature_expectations(
    rng: np.random.Generator, goal, shared: dict, settings: Settings, methods=METHODS
) -> tuple[dict, dict]:
    """f_hat [225] per method (docs/design.md 3.2, 4.1), and diagnostics (LSCDE fallbacks)."""
    st = settings
    M, H, g = st.n_demos, st.horizon, st.gamma
    out, diag = {}, {}
    expert_ns, _, expert_coords = _grid(EXPERT_SHAPE)
    agent_ns, _, agent_coords = _grid(AGENT_SHAPE)

    if any(m in methods for m in ("Proposed", "Proposed (density)", "LinearRegression")):
        tied = _optimal_ties(EXPERT_SHAPE, tuple(goal), g, st.vi_sweeps, st.tie_rtol)
        starts = rng.integers(expert_ns.shape[0], size=M)
        X = expert_coords[rollout(rng, expert_ns, starts, H, tied).ravel()]  # [M*H, 3], row-major over (m, t)
        mod = shared["lscde"]
        if "Proposed" in methods:
            m_x, fb = lscde_ref.conditional_mean(X, mod["u"], mod["v"], mod["alpha"], mod["sigma"], True)
            out["Proposed"] = _f_hat_from_states(nearest_agent_state(m_x), g, M, H)
            diag["lscde_fallbacks"] = int(fb.sum())
        if "Proposed (density)" in methods:
            q = lscde_ref.density_over_states(X, mod["u"], mod["v"], mod["alpha"], mod["sigma"], agent_coords)
            disc = np.tile(g ** np.arange(H), M)
            out["Proposed (density)"] = (disc[:, None] * q).sum(axis=0) / M
        if "LinearRegression" in methods:
            pred = np.column_stack([X, np.ones(len(X))]) @ shared["linreg"]
            out["LinearRegression"] = _f_hat_from_states(nearest_agent_state(pred), g, M, H)
    if "Optimal" in methods:
        tied = _optimal_ties(AGENT_SHAPE, tuple(goal[:2]), g, st.vi_sweeps, st.tie_rtol)
        states = rollout(rng, agent_ns, rng.integers(agent_ns.shape[0], size=M), H, tied)
        out["Optimal"] = discounted_counts(states, agent_ns.shape[0], g).mean(axis=0)
    if "Random" in methods:
        states = rollout(rng, agent_ns, rng.integers(agent_ns.shape[0], size=M), H)
        out["Random"] = discounted_counts(states, agent_ns.shape[0], g).mean(axis=0)
    return out, diag


_VBAR_CACHE: dict = {}


def evaluate_reward(theta, goal, settings: Settings) -> dict:
    """Metrics of one estimated reward R_hat(s) = theta_s (onehot features; docs/design.md 3.5). Losses in 1e-2."""
    st = settings
    agent_ns, stay, agent_coords = _grid(AGENT_SHAPE)
    g_idx = int(mdp_ref.grid_index(AGENT_SHAPE, goal[:2]))
    g_hat = np.flatnonzero(theta == theta.max())
    cache = _VBAR_CACHE.setdefault((st.gamma, st.vi_sweeps), {})
    loss = mdp_ref.policy_loss(agent_ns, g_idx, g_hat, st.gamma, st.vi_sweeps, cache)
    classic = mdp_ref.policy_loss_classic(agent_ns, g_idx, theta, stay, st.gamma, st.vi_sweeps)
    # where the greedy policy of R_hat stops: roll it out H steps from every state
    V_hat = mdp_ref.value_iteration(agent_ns, theta, st.gamma, st.vi_sweeps)
    pi = mdp_ref.greedy_policy(agent_ns, V_hat, stay, st.tie_rtol)
    s = np.arange(agent_ns.shape[0])
    for _ in range(st.horizon):
        s = agent_ns[s, pi[s]]
    term = agent_coords[g_hat].mean(axis=0)
    return dict(
        policy_loss=100.0 * loss,
        policy_loss_classic=100.0 * classic,
        terminal=(float(term[0]), float(term[1])),
        n_tied=int(g_hat.size),
        terminal_share=float(np.isin(s, g_hat).mean()),
        constant_reward=bool(np.all(theta == theta[0])),
    )


def run_one(
    rng: np.random.Generator,
    goal=(7, 7, 7),
    n_paired: int = 100,
    settings: Settings | None = None,
    shared: dict | None = None,
    methods=METHODS,
) -> dict:
    """One repetition of Algorithm 1 for one goal condition (sec. IV-A; docs/design.md 4.1).

    Returns dict(policy_loss, terminal=(x, y), sigma, lam) for Proposed (the `mean` mapping of docs/design.md 3.2),
    with the per-method metrics under "methods" (with REIRL's work: its iterations, ``reirl_iters``, and the
    line-search candidates it evaluated, ``reirl_candidates``, which the benchmark's floor rows count) and timings
    under "seconds". shared (from prepare_repetition)
    lets the goal conditions of one repetition share the paired samples, LSCDE fit and REIRL samples, as
    docs/design.md 4.1 does.
    """
    st = settings or Settings()
    t0 = time.perf_counter()
    if shared is None:
        shared = prepare_repetition(rng, n_paired, st)
    t1 = time.perf_counter()
    f_hats, diag = feature_expectations(rng, goal, shared, st, methods)
    t2 = time.perf_counter()
    per_method = {}
    for name, f_hat in f_hats.items():
        theta, info = reirl_ref.reirl(
            f_hat,
            shared["F"],
            st.epsilon,
            st.reirl_step,
            st.reirl_iters,
            st.reirl_backtracks,
            return_info=True,
        )
        half = info["argmax_trace"][st.reirl_iters // 2 :]
        per_method[name] = dict(
            evaluate_reward(theta, goal, st),
            theta=theta,
            theta_norm=info["theta_norm"],
            prox_grad_norm=info["prox_grad_norm"],
            n_backtrack_exhausted=info["n_backtrack_exhausted"],
            ghat_stable=bool(np.all(half == half[-1])),
            reirl_iters=info["n_iters"],
            reirl_candidates=int(info["candidates"].sum()),
        )
    t3 = time.perf_counter()
    mod = shared["lscde"]
    sg, lg = np.asarray(st.sigma_grid), np.asarray(st.lambda_grid)
    head = per_method.get("Proposed", {})
    return dict(
        policy_loss=head.get("policy_loss"),
        terminal=head.get("terminal"),
        sigma=mod["sigma"],
        lam=mod["lam"],
        sigma_at_edge=bool(mod["sigma"] in (sg[0], sg[-1])),
        lam_at_edge=bool(mod["lam"] in (lg[0], lg[-1])),
        methods=per_method,
        **diag,
        seconds=dict(
            repetition_shared=t1 - t0, lscde_cv=shared["t_lscde"], demos=t2 - t1, reirl_and_metrics=t3 - t2
        ),
    )


def run_table1(seed: int, n_reps: int = 20, settings: Settings | None = None, methods=METHODS, n_paired=100):
    """Table I/II: n_reps repetitions x the three goals, sequentially. Returns dict(results, summary).

    Each repetition's paired samples, LSCDE fit and REIRL samples are shared by the three goals (docs/design.md 4.1);
    demonstrations come from per-goal streams. summary[goal][method] = dict(mean, sd) of the policy loss
    [1e-2] and the terminal state.
    """
    st = settings or Settings()
    results = {goal: [] for goal in GOALS}
    for rep_rng in np.random.default_rng(seed).spawn(n_reps):
        shared_rng, *goal_rngs = rep_rng.spawn(1 + len(GOALS))
        shared = prepare_repetition(shared_rng, n_paired, st)
        for goal, grng in zip(GOALS, goal_rngs, strict=True):
            results[goal].append(run_one(grng, goal, n_paired, st, shared, methods))
    summary = {}
    for goal, runs in results.items():
        summary[goal] = {}
        for name in methods:
            loss = np.array([r["methods"][name]["policy_loss"] for r in runs])
            term = np.array([r["methods"][name]["terminal"] for r in runs])
            summary[goal][name] = dict(
                mean=float(loss.mean()),
                sd=float(loss.std(ddof=1)) if len(loss) > 1 else 0.0,
                terminal_mean=tuple(term.mean(axis=0)),
                terminal_sd=tuple(term.std(axis=0, ddof=1)) if len(term) > 1 else (0.0, 0.0),
            )
    return dict(results=results, summary=summary)


def _main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    t0 = time.perf_counter()
    out = run_table1(args.seed, args.reps)
    print(f"{args.reps} repetitions x {len(GOALS)} goals in {time.perf_counter() - t0:.1f} s")
    print("policy loss [1e-2], mean (sd)")
    print(f"{'method':<20}" + "".join(f"{str(g):>18}" for g in GOALS))
    for name in METHODS:
        cells = [out["summary"][g][name] for g in GOALS]
        print(f"{name:<20}" + "".join(f"{c['mean']:>11.2f} ({c['sd']:.2f})" for c in cells))
    sig = [r["sigma"] for r in out["results"][GOALS[0]]]
    lam = [r["lam"] for r in out["results"][GOALS[0]]]
    print("chosen sigma:", sorted(set(np.round(sig, 4))), " chosen lambda:", sorted(set(np.round(lam, 4))))


if __name__ == "__main__":
    _main()
