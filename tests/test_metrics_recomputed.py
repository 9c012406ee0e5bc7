"""Every per-repetition metric the runner writes, recomputed from the run's own saved arrays by the float64 NumPy
references (reference/), for every built-in domain.

The grid, the link arms and the pendulum run as ``python -m jaxal.reproduce --quick`` runs them (the command of
tests/test_results_schema.py, so the compilation cache serves both), FrozenLake at its CLI test's tiny sizes.
``load_run`` gives each run's metrics [C, M, n_sweep, n_reps] and artifacts.npz (R_hat, theta_raw, the greedy
policy, the pendulum's actor weights); results.json keeps the pendulum's learning curves. A recompute reads only
those, the settings and the domain's fixed tables (their own tests check them), and returns the metric in the same
layout. The saved greedy policy is itself checked to be greedy for the saved R_hat, and the recomputes run again on
rewards with tied maxima and a constant reward, which the runs do not produce.

``CHECKS`` says, for each domain and metric, which recompute checks it, or, where one number per instance cannot be
recomputed from the saved arrays alone (REIRL's iterations need the sampled F, argmax_stable the half-way iterate,
the pendulum's greedy episodes a simulation), which test checks it against a reference instead. A metric that a
run reports and ``CHECKS`` does not list fails ``test_metrics__every_reported_metric_is_listed``.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import pytest

from reference import lake_ref, mdp_ref, pendulum_ref
from tests.conftest import REPO

PARTS = ("grid", "linkarms", "mc2pendulum")
METHODS = ("Proposed", "LinearRegression")
LAKE = ["domain=frozenlake", "domain.goals=[[0,7]]", "domain.n_paired=20", "domain.n_demos=5", "domain.horizon=20",
        "reirl.n_samples=200", "reirl.n_iters=100", "lscde.n_kernels=20", "experiment.n_reps=2",
        "experiment.figures=false", f"experiment.methods=[{','.join(METHODS)}]"]
DOMAINS = ("grid3d2d", "linkarms", "mc2pendulum", "frozenlake")


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    out = tmp_path_factory.mktemp("recomputed")
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    reproduce = [sys.executable, "-m", "jaxal.reproduce", "--quick", "--only", ",".join(PARTS), "--out",
                 str(out / "reproduce"), "experiment.figures=false", f"experiment.methods=[{','.join(METHODS)}]"]
    lake = [sys.executable, "-m", "jaxal", *LAKE, f"hydra.run.dir={out / 'frozenlake'}"]
    with ThreadPoolExecutor(2) as pool:
        procs = list(pool.map(lambda cmd: subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                                                         timeout=900), (reproduce, lake)))
    for proc in procs:
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (root,) = [out / "reproduce" / d for d in os.listdir(out / "reproduce")]
    dirs = {"grid3d2d": root / "grid", "linkarms": root / "linkarms", "mc2pendulum": root / "mc2pendulum",
            "frozenlake": out / "frozenlake"}
    return {name: str(d) for name, d in dirs.items()}


class Ctx(NamedTuple):
    """One run: what load_run gives back, its settings, results.json and the domain's fixed tables."""

    run: object
    s: object
    res: dict
    domain: object

    @property
    def shape(self):
        return tuple(self.res["batch_shape"])

    def per_instance(self, fn) -> np.ndarray:
        """fn(index [c, m, s, r], condition c) for every instance -> float64 [C, M, n_sweep, n_reps]."""
        out = np.empty(self.shape)
        for idx in np.ndindex(*self.shape):
            out[idx] = fn(idx, idx[0])
        return out

    def ties(self, idx) -> np.ndarray:
        from jaxal.core import metrics

        return mdp_ref.argmax_ties(self.run.artifacts["R_hat"][idx], metrics.ARGMAX_RTOL)


@pytest.fixture(scope="module")
def runs(run_dirs):
    from jaxal import config, load_run, registry

    out = {}
    for name, folder in run_dirs.items():
        run = load_run(folder)
        s = config.load(run.settings)
        with open(os.path.join(folder, "results.json")) as fh:
            res = json.load(fh)
        out[name] = Ctx(run, s, res, registry.get(s.domain.name).build(s))
    return out


# ------------------------------------------------------------------------------------------ every domain


def theta_norm(ctx):
    return np.linalg.norm(ctx.run.artifacts["theta_raw"].astype(np.float64), axis=-1)


def scale_defined(ctx):
    """1 exactly where REIRL stopped on the gradient rule (a bounded dual's maximiser), from the saved stop reason."""
    from jaxal.core import reirl

    return (ctx.run.metrics["reirl_stop_reason"] == reirl.STOP_REASONS.index("gradient")).astype(np.float64)


def constant_reward(ctx):
    return ctx.per_instance(lambda idx, c: float(ctx.ties(idx).all()))


# ------------------------------------------------------------------------------------------ grid3d2d


def _grid(ctx):
    d = ctx.s.domain
    next_state, stay = mdp_ref.grid_next_state(d.agent_shape)
    coords = mdp_ref.grid_coords(d.agent_shape).astype(np.float64)
    goals = [int(mdp_ref.grid_index(d.agent_shape, g[: len(d.agent_shape)])) for g in d.goals]
    return next_state, stay, coords, goals


def grid_policy_loss(ctx):
    """100 L: mean_s |Vbar_g - Vbar_ghat| by value iteration, averaged over the states tied for argmax R_hat."""
    next_state, _, _, goals = _grid(ctx)
    cache = {}
    return ctx.per_instance(lambda idx, c: 100.0 * mdp_ref.policy_loss(
        next_state, goals[c], np.flatnonzero(ctx.ties(idx)), ctx.s.reirl.gamma, ctx.s.vi.n_sweeps, cache))


def grid_policy_loss_classic(ctx):
    """The saved greedy policy evaluated exactly under the true reward, against V* of n_sweeps value iterations."""
    next_state, _, _, goals = _grid(ctx)
    gamma, n = ctx.s.reirl.gamma, ctx.s.vi.n_sweeps

    def one(idx, c):
        true = mdp_ref.onehot_reward(next_state.shape[0], goals[c])
        v_star = mdp_ref.value_iteration(next_state, true, gamma, n)
        v_pi = mdp_ref.evaluate_policy(next_state, ctx.run.artifacts["greedy_policy"][idx], true, gamma)
        return np.abs(v_star - v_pi).mean() / v_star.max()

    return ctx.per_instance(one)


def grid_terminal_share(ctx):
    """The saved greedy policy followed for ``horizon`` steps from every state: the share ending at argmax R_hat."""
    next_state = _grid(ctx)[0]

    def one(idx, c):
        final = mdp_ref.follow_policy(next_state, ctx.run.artifacts["greedy_policy"][idx],
                                      np.arange(next_state.shape[0]), ctx.s.domain.horizon)
        return ctx.ties(idx)[final].mean()

    return ctx.per_instance(one)


def grid_terminal(axis: int):
    def recompute(ctx):
        coords = _grid(ctx)[2]
        return ctx.per_instance(lambda idx, c: coords[ctx.ties(idx), axis].mean())

    return recompute


EPS32 = float(np.finfo(np.float32).eps)


def tabular_vi(sweep_fn):
    """vi_sweeps and vi_residual recomputed by the reference's value iteration on the saved R_hat.

    The engine iterates in float32: its residual max |V_n - V_n-1| carries up to ~2 eps max |V| of rounding, so its
    stop (the first sweep with residual <= vi.tol max |V|) may come at any sweep where the exact residual lies
    within (vi.tol +- 2 eps) max |V|. vi_sweeps is checked against that band of the float64 iteration, vi_residual
    against the float64 residual at the engine's own sweep count, to 2 eps max |V|.

    ``sweep_fn(ctx, reward) -> fn(V) -> V'``: one sweep of the domain's value iteration.
    """

    def trace(ctx, idx):
        sweep = sweep_fn(ctx, ctx.run.artifacts["R_hat"][idx])
        V, out = np.zeros(ctx.run.artifacts["R_hat"][idx].shape), []
        for _ in range(ctx.s.vi.n_sweeps):
            V_new = sweep(V)
            out.append((float(np.abs(V_new - V).max()), float(np.abs(V_new).max())))
            V = V_new
        return np.asarray(out)  # [n_sweeps, (residual, max |V|)]

    def sweeps(ctx):
        def one(idx, c):
            res, scale = trace(ctx, idx).T
            n_lo = _first_or_cap(res <= (ctx.s.vi.tol + 2 * EPS32) * scale)
            n_hi = _first_or_cap(res <= (ctx.s.vi.tol - 2 * EPS32) * scale)
            return (n_lo + n_hi) / 2, (n_hi - n_lo) / 2

        got = {idx: one(idx, idx[0]) for idx in np.ndindex(*ctx.shape)}
        return ctx.per_instance(lambda idx, c: got[idx][0]), ctx.per_instance(lambda idx, c: got[idx][1])

    def residual(ctx):
        def one(idx, c):
            res, scale = trace(ctx, idx)[int(ctx.run.metrics["vi_sweeps"][idx]) - 1]
            return res, 2 * EPS32 * scale

        got = {idx: one(idx, idx[0]) for idx in np.ndindex(*ctx.shape)}
        return ctx.per_instance(lambda idx, c: got[idx][0]), ctx.per_instance(lambda idx, c: got[idx][1])

    return sweeps, residual


def _first_or_cap(flags) -> float:
    """The 1-based index of the first True, or the length (the cap) if none."""
    return float(np.argmax(flags) + 1) if flags.any() else float(len(flags))


def _deterministic_vi(next_state_of):
    def sweep_fn(ctx, reward):
        next_state, r, gamma = next_state_of(ctx), np.asarray(reward, np.float64), ctx.s.reirl.gamma
        return lambda V: r + gamma * V[next_state].max(axis=1)

    return sweep_fn


GRID_VI_SWEEPS, GRID_VI_RESIDUAL = tabular_vi(_deterministic_vi(lambda ctx: _grid(ctx)[0]))


# ------------------------------------------------------------------------------------------ linkarms


def _arms_final(ctx, idx):
    arms = ctx.domain.params
    return int(mdp_ref.follow_policy(np.asarray(arms.agent.table), ctx.run.artifacts["greedy_policy"][idx],
                                     int(arms.agent_init), ctx.s.domain.eval_steps))


def arms_end(i: int):
    """Coordinate i of the link end points (x1, y1, x2, y2, x3, y3) of the greedy rollout's terminal posture."""

    def recompute(ctx):
        feats = np.asarray(ctx.domain.params.agent.state_features, np.float64)
        return ctx.per_instance(lambda idx, c: feats[_arms_final(ctx, idx), i])

    return recompute


def _expert_direction(ctx, c) -> float:
    """atan2 of the expert's tip, unit links at its goal's absolute angles (rounded to the 16-bin lattice)."""
    angles = np.deg2rad(np.asarray(ctx.s.domain.expert_goals[c], np.float64))
    angles = np.rint(angles / (np.pi / 8)) * (np.pi / 8)
    return float(np.arctan2(np.sin(angles).sum(), np.cos(angles).sum()))


def _arms_direction_error(ctx, idx, c) -> float:
    feats = np.asarray(ctx.domain.params.agent.state_features, np.float64)
    tip = feats[_arms_final(ctx, idx), -2:]
    gap = np.arctan2(tip[1], tip[0]) - _expert_direction(ctx, c)
    return abs((gap + np.pi) % (2 * np.pi) - np.pi)


def arms_direction_error_deg(ctx):
    return ctx.per_instance(lambda idx, c: np.rad2deg(_arms_direction_error(ctx, idx, c)))


def arms_direction_match(ctx):
    from jaxal.domains import linkarms

    half_bin = np.pi / 16  # half of a 22.5-degree bin (sec. IV-B)
    return ctx.per_instance(lambda idx, c: float(_arms_direction_error(ctx, idx, c)
                                                 <= half_bin + linkarms.DIRECTION_TOL))


def arms_goal_reached(ctx):
    goals = np.asarray(ctx.domain.params.agent_goal)
    return ctx.per_instance(lambda idx, c: np.nan if goals[c] < 0 else float(_arms_final(ctx, idx) == goals[c]))


def arms_terminal_fixed(ctx):
    nxt = np.asarray(ctx.domain.params.agent.table)

    def one(idx, c):
        final = _arms_final(ctx, idx)
        return float(nxt[final, ctx.run.artifacts["greedy_policy"][idx][final]] == final)

    return ctx.per_instance(one)


def arms_terminal_at_argmax(ctx):
    return ctx.per_instance(lambda idx, c: float(ctx.ties(idx)[_arms_final(ctx, idx)]))


ARMS_VI_SWEEPS, ARMS_VI_RESIDUAL = tabular_vi(
    _deterministic_vi(lambda ctx: np.asarray(ctx.domain.params.agent.table)))


# ------------------------------------------------------------------------------------------ frozenlake


def _lake(ctx):
    """(P [A, S, S] from gymnasium's own table, d_0, goals, (row, col) of every cell)."""
    P, start, n_cols = _lake_model(ctx.s.domain.map_name, bool(ctx.s.domain.is_slippery))
    goals = [int(r) * n_cols + int(col) for r, col in ctx.s.domain.goals]
    coords = np.stack(np.divmod(np.arange(P.shape[1]), n_cols), axis=1).astype(np.float64)
    return P, start, goals, coords


@functools.cache
def _lake_model(map_name: str, is_slippery: bool):
    import gymnasium

    env = gymnasium.make("FrozenLake-v1", map_name=map_name, is_slippery=is_slippery)
    return lake_ref.transitions(env), lake_ref.start_distribution(env), np.asarray(env.unwrapped.desc).shape[1]


def _lake_vi(ctx, reward):
    """One sweep of the greedy stage's value iteration: the lake with the cells of highest R_hat absorbing."""
    from jaxal.core import metrics

    P = lake_ref.absorbing(_lake(ctx)[0], mdp_ref.argmax_ties(reward, metrics.ARGMAX_RTOL))
    r, gamma = np.asarray(reward, np.float64), ctx.s.reirl.gamma
    return lambda V: r + gamma * (P @ V).max(axis=0)


LAKE_VI_SWEEPS, LAKE_VI_RESIDUAL = tabular_vi(_lake_vi)


def lake_policy_loss(ctx):
    """100 L with Vbar_g' of "reach g'" (g' absorbing) for every tied candidate g', by float64 value iteration."""
    P, _, goals, _ = _lake(ctx)
    gamma, n = ctx.s.reirl.gamma, ctx.s.vi.n_sweeps
    cache = {}

    def vbar(g):
        if g not in cache:
            v = lake_ref.reach_goal_values(P, g, gamma, n)
            cache[g] = v / v.max()
        return cache[g]

    return ctx.per_instance(lambda idx, c: 100.0 * np.mean(
        [np.abs(vbar(goals[c]) - vbar(g)).mean() for g in np.flatnonzero(ctx.ties(idx))]))


def lake_policy_loss_classic(ctx):
    P, _, goals, _ = _lake(ctx)
    gamma, n = ctx.s.reirl.gamma, ctx.s.vi.n_sweeps

    def one(idx, c):
        task = lake_ref.absorbing(P, [goals[c]])
        true = mdp_ref.onehot_reward(P.shape[1], goals[c])
        v_star = lake_ref.reach_goal_values(P, goals[c], gamma, n)
        v_pi = lake_ref.evaluate_policy(task, ctx.run.artifacts["greedy_policy"][idx], true, gamma)
        return np.abs(v_star - v_pi).mean() / v_star.max()

    return ctx.per_instance(one)


def lake_success_rate(ctx):
    P, start, goals, _ = _lake(ctx)
    return ctx.per_instance(lambda idx, c: lake_ref.success_probability(
        P, ctx.run.artifacts["greedy_policy"][idx], start, goals[c], ctx.s.domain.eval_steps))


def lake_terminal(axis: int):
    def recompute(ctx):
        coords = _lake(ctx)[3]
        return ctx.per_instance(lambda idx, c: coords[ctx.ties(idx), axis].mean())

    return recompute


# ------------------------------------------------------------------------------------------ mc2pendulum


def _pendulum_reward(ctx, idx, points) -> np.ndarray:
    """R_hat(points) / max |R_hat| over the reward lattice, from theta_raw and the lattice's centres and widths."""
    p = ctx.domain.params
    centres, widths = np.asarray(p.reward_centres, np.float64), np.asarray(p.reward_widths, np.float64)
    theta = ctx.run.artifacts["theta_raw"][idx].astype(np.float64)
    lattice = pendulum_ref.rbf(centres, centres, widths) @ theta
    scale = np.abs(lattice).max()
    return pendulum_ref.rbf(np.asarray(points, np.float64), centres, widths) @ theta / (scale if scale > 0 else 1.0)


def pendulum_reward_upright(ctx):
    return ctx.per_instance(lambda idx, c: _pendulum_reward(ctx, idx, [[np.pi, 0.0], [-np.pi, 0.0]]).mean())


def pendulum_reward_hanging(ctx):
    return ctx.per_instance(lambda idx, c: _pendulum_reward(ctx, idx, [[0.0, 0.0]])[0])


def pendulum_argmax(axis: int):
    """|phi| or |phi_dot| of the lattice centres tied for max R_hat, averaged over the ties."""

    def recompute(ctx):
        centres = np.abs(np.asarray(ctx.domain.params.reward_centres, np.float64))
        return ctx.per_instance(lambda idx, c: centres[ctx.ties(idx), axis].mean())

    return recompute


def _curves(ctx):
    """Episode lengths [M, R, E] of the learning curves results.json keeps, in the batch's method order."""
    lc = ctx.res["domain_results"]["learning_curves"]
    return np.asarray([lc[m]["steps"] for m in ctx.res["methods"]], np.float64)


def _per_trial(ctx, fn) -> np.ndarray:
    """fn(steps [E]) for every method and trial, in the batch layout [1, M, 1, R]."""
    steps = _curves(ctx)
    return np.asarray([[fn(steps[m, r]) for r in range(steps.shape[1])] for m in range(steps.shape[0])])[None, :,
                                                                                                        None]


def pendulum_mean_steps(ctx):
    return _per_trial(ctx, np.mean)


def pendulum_first_below(ctx):
    g = ctx.s.domain.dpg
    return _per_trial(ctx, lambda st: pendulum_ref.first_below(pendulum_ref.moving_average(st, g.window),
                                                               g.threshold, g.window))


def pendulum_final_moving_average(ctx):
    return _per_trial(ctx, lambda st: pendulum_ref.moving_average(st, ctx.s.domain.dpg.window)[-1])


def pendulum_final_ma_below(ctx):
    g = ctx.s.domain.dpg
    return _per_trial(ctx, lambda st: float(pendulum_ref.moving_average(st, g.window)[-1] < g.threshold))


# ------------------------------------------------------------------------------------------ the table

# A solver diagnostic that the saved arrays cannot reproduce: the test that checks it against a reference.
LINE_SEARCH = ("tests.test_metrics_recomputed::"
               "test_metrics__reirl_step_and_ladder_chunks_follow_the_reference_line_search")
REIRL_ELSEWHERE = {
    "reirl_iters": "tests.test_reirl::test_reirl__stopping_rules_match_reference",
    "reirl_stop_reason": "tests.test_reirl::test_reirl__stopping_rules_match_reference",
    "reirl_grad_norm": "tests.test_reirl::test_reirl__matches_reference",
    "reirl_step": LINE_SEARCH,
    "reirl_ladder_chunks": LINE_SEARCH,
    "reirl_nonfinite_steps": "tests.test_reirl::test_reirl__overflowing_candidates_are_refused_and_counted",
    "lscde_fallbacks": "tests.test_mapping::test_mapping__fallbacks_are_counted_not_nan",
    "argmax_stable": "tests.test_metrics_recomputed::test_metrics__argmax_stable_compares_the_half_way_ties",
}
PENDULUM_GREEDY = "tests.test_metrics_recomputed::test_metrics__pendulum_greedy_episode_from_the_saved_actor"
COMMON = {"reirl_theta_norm": theta_norm, "reirl_scale_defined": scale_defined, "constant_reward": constant_reward,
          **REIRL_ELSEWHERE}
CHECKS = {
    "grid3d2d": {
        **COMMON,
        "policy_loss_1e-2": grid_policy_loss,
        "policy_loss_classic": grid_policy_loss_classic,
        "terminal_share": grid_terminal_share,
        "terminal_x": grid_terminal(0),
        "terminal_y": grid_terminal(1),
        "vi_sweeps": GRID_VI_SWEEPS,
        "vi_residual": GRID_VI_RESIDUAL,
    },
    "linkarms": {
        **COMMON,
        **{f"end{k}_{a}": arms_end(2 * (k - 1) + i) for k in (1, 2, 3) for i, a in enumerate("xy")},
        "direction_error_deg": arms_direction_error_deg,
        "direction_match": arms_direction_match,
        "goal_reached": arms_goal_reached,
        "terminal_fixed": arms_terminal_fixed,
        "terminal_at_argmax": arms_terminal_at_argmax,
        "vi_sweeps": ARMS_VI_SWEEPS,
        "vi_residual": ARMS_VI_RESIDUAL,
    },
    "frozenlake": {
        **COMMON,
        "policy_loss_1e-2": lake_policy_loss,
        "policy_loss_classic": lake_policy_loss_classic,
        "success_rate": lake_success_rate,
        "terminal_row": lake_terminal(0),
        "terminal_col": lake_terminal(1),
        "vi_sweeps": LAKE_VI_SWEEPS,
        "vi_residual": LAKE_VI_RESIDUAL,
    },
    "mc2pendulum": {
        **COMMON,
        "reward_upright": pendulum_reward_upright,
        "reward_hanging": pendulum_reward_hanging,
        "reward_argmax_abs_phi": pendulum_argmax(0),
        "reward_argmax_abs_phi_dot": pendulum_argmax(1),
        "mean_steps": pendulum_mean_steps,
        "first_below_episode": pendulum_first_below,
        "final_moving_average": pendulum_final_moving_average,
        "final_ma_below": pendulum_final_ma_below,
        # from the saved actor weights (and, on actors that swing up, the same rollout)
        "success_share": PENDULUM_GREEDY,
        "greedy_steps": PENDULUM_GREEDY,
        "starts_success_share": PENDULUM_GREEDY,
    },
}
# (rtol, atol) of a recompute against the engine's float32 metric; absent: exact. The policy losses and R_hat
# diagnostics are float32 table look-ups and products; the classical loss and the success rate follow float32 value
# iterations and matrix powers.
TOLERANCE = {
    "policy_loss_1e-2": (1e-5, 1e-6),
    "policy_loss_classic": (1e-4, 1e-6),
    "success_rate": (1e-4, 1e-6),
    "reirl_theta_norm": (1e-6, 0.0),
    "terminal_x": (1e-6, 0.0), "terminal_y": (1e-6, 0.0), "terminal_row": (1e-6, 0.0), "terminal_col": (1e-6, 0.0),
    "reward_upright": (1e-5, 1e-6), "reward_hanging": (1e-5, 1e-6),
    "reward_argmax_abs_phi": (1e-6, 0.0), "reward_argmax_abs_phi_dot": (1e-6, 0.0),
    "direction_error_deg": (1e-5, 1e-4),
    **{f"end{k}_{a}": (1e-6, 1e-6) for k in (1, 2, 3) for a in "xy"},
    "final_moving_average": (1e-6, 0.0),
    "mean_steps": (1e-12, 0.0),
}


def test_metrics__the_table_covers_every_built_in_domain():
    """The domains jaxal's pyproject.toml registers are the ones this test runs and lists."""
    import tomllib

    with open(os.path.join(REPO, "pyproject.toml"), "rb") as fh:
        built_in = tomllib.load(fh)["project"]["entry-points"]["jaxal.domains"]
    assert set(CHECKS) == set(DOMAINS) == set(built_in), sorted(built_in)


def test_metrics__every_reported_metric_is_listed(runs):
    """What each run reports per repetition (results.json, per_repetition.csv, the tables) is what CHECKS lists."""
    for name, ctx in runs.items():
        reported, listed = set(ctx.run.metrics), set(CHECKS[name])
        assert not reported - listed, (name, "reported but checked nowhere", sorted(reported - listed))
        assert not listed - reported, (name, "listed but not reported", sorted(listed - reported))


def test_metrics__each_pointer_names_a_test_that_checks_the_metric():
    """A metric checked elsewhere names a test function that exists and mentions what it checks."""
    import inspect

    names = {"reirl_iters": "n_iters", "reirl_stop_reason": "stop_reason", "reirl_grad_norm": "grad_norm",
             "reirl_step": "step", "reirl_ladder_chunks": "ladder_chunk", "reirl_nonfinite_steps": "nonfinite_steps",
             "lscde_fallbacks": "n_fb", "argmax_stable": "argmax_stable", "vi_sweeps": "sweeps",
             "vi_residual": "residual", "success_share": "reached", "greedy_steps": "steps",
             "starts_success_share": "reached"}
    for domain, table in CHECKS.items():
        for metric, check in table.items():
            if callable(check):
                continue
            module, func = check.split("::")
            fn = getattr(importlib.import_module(module), func, None)
            assert callable(fn) and func.startswith("test_"), (domain, metric, check)
            assert names[metric] in inspect.getsource(fn), (domain, metric, check)


@pytest.mark.parametrize("domain", DOMAINS)
def test_metrics__recomputed_from_the_saved_arrays(runs, domain):
    ctx = runs[domain]
    recomputed = [m for m, check in CHECKS[domain].items() if callable(check)]
    failing = {m: bad for m in recomputed if (bad := mismatch(ctx, m, ctx.run.metrics[m]))}
    assert not failing, sorted(failing)
    assert len(recomputed) >= 4, domain


def mismatch(ctx, metric: str, got: np.ndarray) -> list:
    """The first few instances [(index, reported, recomputed)] where ``got`` differs from the recompute."""
    want = CHECKS[ctx.s.domain.name][metric](ctx)
    rtol, atol = TOLERANCE.get(metric, (0.0, 0.0))
    if isinstance(want, tuple):  # (value, a tolerance per instance that the recompute derived)
        want, atol = want
    want = np.asarray(want, np.float64)
    assert want.shape == got.shape, (metric, want.shape, got.shape)
    bad = np.argwhere(~np.isclose(got, want, rtol=rtol, atol=atol, equal_nan=True))
    return [(tuple(int(j) for j in i), float(got[tuple(i)]), float(want[tuple(i)])) for i in bad[:3]]


# A greedy outcome whose float64 trajectory passes this close (rad) to the upright window's edge could flip with the
# engine's float32 rounding; such an instance is counted, not compared.
EDGE_RAD = 1e-4


def test_metrics__pendulum_greedy_episode_from_the_saved_actor(runs):
    """greedy_steps, success_share and starts_success_share: the saved final actor weights rolled out by the float64
    pendulum reference, from hanging and from each evaluation start."""
    from jaxal.domains.mc2pendulum.task import eval_start_angles

    ctx = runs["mc2pendulum"]
    p, g = ctx.domain.params, ctx.s.domain.dpg
    centres, widths = np.asarray(p.dpg_centres, np.float64), np.asarray(p.dpg_widths, np.float64)
    starts = eval_start_angles(g.eval_starts).astype(np.float64)
    compared = borderline = 0
    for idx in np.ndindex(*ctx.shape):
        actor = ctx.run.artifacts["dpg_actor_theta"][idx]
        steps, reached, margin = pendulum_ref.greedy_episode(actor, centres, widths, p.pendulum, 0.0, g.max_steps)
        outcomes = [pendulum_ref.greedy_episode(actor, centres, widths, p.pendulum, phi, g.max_steps)
                    for phi in starts]
        if min([margin] + [o[2] for o in outcomes]) < EDGE_RAD:
            borderline += 1
            continue
        assert ctx.run.metrics["greedy_steps"][idx] == steps, idx
        assert ctx.run.metrics["success_share"][idx] == float(reached), idx
        np.testing.assert_allclose(ctx.run.metrics["starts_success_share"][idx], np.mean([o[1] for o in outcomes]),
                                   rtol=1e-12, err_msg=str(idx))
        compared += 1
    assert compared >= 1 and borderline <= compared, (compared, borderline)


@pytest.mark.parametrize("domain", DOMAINS)
def test_metrics__argmax_stable_compares_the_half_way_ties(runs, domain):
    """argmax_stable is 1 exactly where the states tied for max R_hat under theta and under the half-way iterate
    theta_half are the same: each domain's evaluate on a saved theta with theta_half = theta / 2 (the same ties),
    -theta (others), 0 (a constant reward) and both 0, against the ties of the R_hat evaluate returns for each."""
    import jax
    import jax.numpy as jnp

    from jaxal.core import metrics

    ctx = runs[domain]
    theta = np.asarray(ctx.run.artifacts["theta_raw"][(0,) * len(ctx.shape)])
    thetas = np.stack([theta, theta, theta, np.zeros_like(theta)])
    halves = np.stack([theta / 2, -theta, np.zeros_like(theta), np.zeros_like(theta)])
    gamma = jnp.asarray(ctx.s.reirl.gamma, theta.dtype)
    evaluate = jax.jit(jax.vmap(lambda th, h: ctx.domain.evaluate(ctx.domain.params, 0, th, h, gamma)))
    out, half_out = evaluate(thetas, halves), evaluate(halves, halves)
    stable = np.asarray(out["argmax_stable"]).astype(bool)
    for i in range(len(thetas)):
        ties = mdp_ref.argmax_ties(np.asarray(out["R_hat"][i]), metrics.ARGMAX_RTOL)
        half_ties = mdp_ref.argmax_ties(np.asarray(half_out["R_hat"][i]), metrics.ARGMAX_RTOL)
        assert stable[i] == np.array_equal(ties, half_ties), (domain, i)
    assert stable.tolist() == [True, False, False, True], (domain, stable)  # the cases meant what they say


@pytest.mark.parametrize("accelerate", [False, True])
@pytest.mark.parametrize("chunk", [1, 4])
def test_metrics__reirl_step_and_ladder_chunks_follow_the_reference_line_search(chunk, accelerate):
    """reirl_step (the step accepted at the last iteration) and reirl_ladder_chunks (the mean number of candidate
    chunks evaluated per iteration, ceil(candidates / chunk)) against the float64 reference's line search, in float64
    on a problem whose curvature makes every iteration backtrack, away from the optimum (where rounding decides)."""
    import jax

    from jaxal.core import reirl
    from reference import reirl_ref

    rng = np.random.default_rng(1)
    F = 10.0 * rng.uniform(0, 3, (60, 6))
    f_hat = F[:15].mean(0)
    with jax.enable_x64(True):
        res = jax.jit(reirl.reirl, static_argnames=("static",))(
            f_hat, F, reirl.REIRLHyper(0.05, 1.0),
            static=reirl.REIRLStatic(n_iters=8, max_backtracks=12, ladder_chunk=chunk, accelerate=accelerate,
                                     until_converged=False))
        step, chunks = float(res.step), float(res.ladder_chunks)
    _, info = reirl_ref.reirl(f_hat, F, 0.05, 1.0, 8, 12, return_info=True, accelerate=accelerate)
    assert info["step"] < 0.1  # it backtracked
    assert step == info["step"]
    np.testing.assert_allclose(chunks, np.mean(-(-info["candidates"] // chunk)), rtol=1e-12)


@pytest.mark.parametrize("domain", DOMAINS)
def test_metrics__recomputed_on_tied_and_constant_rewards(runs, domain):
    """The runs' rewards have one argmax state; here each domain's evaluate scores rewards with ties for the
    maximum (a saved theta with its maximum copied to other states, on the one-hot domains) and a constant one
    (theta = 0), and the same recomputes as above check every metric it reports: ties are averaged over, a
    constant reward ties everything."""
    import types

    import jax
    import jax.numpy as jnp

    ctx = runs[domain]
    theta = np.asarray(ctx.run.artifacts["theta_raw"][(0,) * len(ctx.shape)])
    cases = [np.zeros_like(theta)]
    if ctx.s.features.kind == "onehot":  # R_hat = theta: copying the maximum ties those states exactly
        order = np.argsort(theta)[::-1]
        for n_tied in (2, 5):
            tied = theta.copy()
            tied[order[:n_tied]] = theta.max()
            cases.append(tied)
    thetas = np.stack(cases)
    gamma = jnp.asarray(ctx.s.reirl.gamma, theta.dtype)
    n_cond = ctx.shape[0]
    evaluate = jax.jit(jax.vmap(jax.vmap(lambda c, th: ctx.domain.evaluate(ctx.domain.params, c, th, th, gamma),
                                         in_axes=(None, 0)), in_axes=(0, None)))
    out = {k: np.asarray(v) for k, v in evaluate(jnp.arange(n_cond), thetas).items()}  # [C, cases, ...]
    shape = (n_cond, 1, 1, len(cases))
    arrays = {"R_hat": out.pop("R_hat"), "theta_raw": np.broadcast_to(thetas, (n_cond,) + thetas.shape)}
    if "greedy_policy" in out:
        arrays["greedy_policy"] = out.pop("greedy_policy")
    arrays = {k: v.reshape(shape + v.shape[2:]) for k, v in arrays.items()}
    reported = {k: v.reshape(shape).astype(np.float64) for k, v in out.items()}
    fake = Ctx(types.SimpleNamespace(artifacts=arrays, metrics=reported), ctx.s, {"batch_shape": list(shape)},
               ctx.domain)
    checked = [m for m in reported if callable(CHECKS[domain][m])]
    failing = {m: bad for m in checked if (bad := mismatch(fake, m, reported[m]))}
    assert not failing, sorted(failing)
    assert "constant_reward" in checked and np.all(reported["constant_reward"][..., 0] == 1), domain
    assert np.all(reported["constant_reward"][..., 1:] == 0), domain


def _greedy_q(ctx, idx):
    """(Q [S, A] of the saved R_hat by float64 value iteration to vi.tol, its error bound): the model the domain's
    greedy stage solves (the lake with the cells of highest R_hat absorbing)."""
    from jaxal.core import metrics

    reward, gamma = ctx.run.artifacts["R_hat"][idx].astype(np.float64), ctx.s.reirl.gamma
    if ctx.s.domain.name == "frozenlake":
        P = lake_ref.absorbing(_lake(ctx)[0], mdp_ref.argmax_ties(reward, metrics.ARGMAX_RTOL))
        V, res, _ = lake_ref.value_iteration(P, reward, gamma, ctx.s.vi.n_sweeps, ctx.s.vi.tol)
        q = reward[:, None] + gamma * (P @ V).T
    else:
        nxt = _grid(ctx)[0] if ctx.s.domain.name == "grid3d2d" else np.asarray(ctx.domain.params.agent.table)
        V, res = mdp_ref.value_iteration(nxt, reward, gamma, ctx.s.vi.n_sweeps, return_residual=True,
                                         tol=ctx.s.vi.tol)
        q = reward[:, None] + gamma * V[nxt]
    return q, gamma * res / (1 - gamma)  # |V - V*| <= gamma r / (1 - gamma) after a sweep of residual r


@pytest.mark.parametrize("domain", ["grid3d2d", "linkarms", "frozenlake"])
def test_metrics__the_saved_greedy_policy_is_greedy_for_the_saved_reward(runs, domain):
    """The recomputes above evaluate the saved greedy policy; here it is checked to be greedy for the saved R_hat:
    in every state its action is within the tie tolerance (mdp.TIE_RTOL of the best Q) and the two value
    iterations' convergence error of the best action under the float64 reference's Q."""
    from jaxal.core import mdp

    ctx = runs[domain]
    for idx in np.ndindex(*ctx.shape):
        q, err = _greedy_q(ctx, idx)
        policy = ctx.run.artifacts["greedy_policy"][idx]
        best = q.max(axis=1)
        chosen = q[np.arange(q.shape[0]), policy]
        slack = mdp.TIE_RTOL * np.abs(best) + 2 * ctx.s.reirl.gamma * err
        bad = np.flatnonzero(chosen < best - slack)
        assert not bad.size, (domain, idx, bad[:5], (best - chosen)[bad[:5]], slack[bad[:5]])


def test_metrics__pendulum_greedy_episodes_of_pumping_actors_match_the_reference(runs):
    """At the runs' tiny sizes the learned actors do not swing up from hanging, so the greedy episode that gives
    greedy_steps and success_share is also checked on actors that do: energy pumping mu = u sign(phi_dot) on the
    DPG lattice, at several gains, through the stage's own compiled rollout (copdac.greedy_fn) against the float64
    pendulum reference."""
    import jax.numpy as jnp

    from jaxal.core import dpg
    from jaxal.domains.mc2pendulum import copdac
    from jaxal.domains.mc2pendulum.task import PendulumTaskParams

    ctx = runs["mc2pendulum"]
    p, g = ctx.domain.params, ctx.s.domain.dpg
    centres, widths = np.asarray(p.dpg_centres, np.float64), np.asarray(p.dpg_widths, np.float64)
    max_steps = 200
    gains = np.linspace(0.4, 2.0, 9)
    pump = np.sign(centres[:, 1])
    actors = np.asarray([np.append(gain * pump, 0.5) for gain in gains], np.float32)  # [B, K + 1]: a push
    n = len(gains)
    hyper = dpg.DPGHyper(*(jnp.asarray(v, jnp.float32) for v in (
        g.sigma_b, g.a_theta, g.a_w, g.a_v, g.gamma, p.pendulum.max_torque)))
    zeros = jnp.zeros(actors.shape, jnp.float32)
    carry = dpg.DPGCarry(dpg.DPGWeights(jnp.asarray(actors), zeros, zeros), hyper,
                         PendulumTaskParams(p, jnp.zeros((n, p.reward_centres.shape[0]), jnp.float32),
                                            jnp.zeros(n, jnp.float32)))
    out = copdac.greedy_fn(dpg.DPGStatic(max_steps=max_steps, project_actor=g.project_actor))(carry)
    steps, reached = np.asarray(out.steps), np.asarray(out.reached)
    compared = []
    for i in range(n):
        ref_steps, ref_reached, margin = pendulum_ref.greedy_episode(actors[i], centres, widths, p.pendulum, 0.0,
                                                                     max_steps)
        if margin < EDGE_RAD:
            continue
        assert (int(steps[i]), bool(reached[i])) == (ref_steps, ref_reached), (gains[i], steps[i], ref_steps)
        compared.append(ref_steps)
    assert len(compared) >= n - 1 and len(set(compared)) > 2, compared  # reached at different steps, or not


def test_metrics__every_table_cell_is_the_mean_and_sd_of_the_per_repetition_values(run_dirs, runs):
    """The tables (*.csv beside results.json) summarise the per-repetition values checked above: each cell's mean,
    sample sd (ddof 1) and n of the finite values, to the 6 significant digits the CSV keeps."""
    import csv
    import glob

    from jaxal import config

    for name, folder in run_dirs.items():
        ctx = runs[name]
        per_rep = ctx.res["per_repetition"]
        labels = {}  # a table's method label -> the engine's method name
        for spec in config.domain_module(ctx.s.domain.name).tables(ctx.s):
            labels.update({(spec.method_labels or {}).get(m, m): m for m in ctx.res["methods"]})
        tables = [f for f in sorted(glob.glob(os.path.join(folder, "*.csv"))) if not f.endswith("per_repetition.csv")]
        assert tables, name
        for path in tables:
            with open(path, newline="") as fh:
                rows = list(csv.DictReader(fh))
            assert rows, path
            for r in rows:
                v = np.asarray([np.nan if x is None else x
                                for x in per_rep[r["condition"]][labels[r["method"]]][r["metric"]]], np.float64)
                v = v[np.isfinite(v)]
                want = (v.mean(), v.std(ddof=1) if v.size > 1 else 0.0, v.size)
                np.testing.assert_allclose([float(r["mean"]), float(r["sd"])], want[:2], rtol=1e-5, atol=1e-12,
                                           err_msg=f"{path} {r}")
                assert int(r["n"]) == want[2], (path, r)
