"""3D -> 2D grid world (paper sec. IV-A; docs/design.md 4.1).

Expert: states (x, y, z) in {1..15}^3, 27 actions {-1,0,1}^3 clipped at the border, reward 1 at the goal x^g.
Agent: (x, y) in {1..15}^2, 9 actions. Features are the coordinates; the agent's true goal is (x^g_1, x^g_2).
Paired samples: y^c uniform over agent states (with replacement), x^c = (y^c, z) with z uniform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import figures as jfig
from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import features, mdp, metrics, tabular
from jaxal.core.tabular import TabularMDP
from jaxal.domains import tabular as domain_tabular
from jaxal.domains.base import Domain, DomainSpec, PaperRef, TableSpec
from jaxal.io import new_figure, save_figure

_SHAPE = rules.Rule(lambda shape: len(shape) >= 1 and all(isinstance(n, int) and n >= 1 for n in shape),
                    "a non-empty list of positive integers")


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of the grid world (configs/domain/grid3d2d.yaml)."""

    name: str = "grid3d2d"
    expert_shape: tuple[int, ...] = rules.field((15, 15, 15), _SHAPE)  # and one more axis than agent_shape
    agent_shape: tuple[int, ...] = rules.field((15, 15), _SHAPE)
    goals: tuple[Any, ...] = rules.field(  # each on the expert grid, no repeats: validate
        ((7, 7, 7), (12, 12, 3), (12, 12, 12)), rules.non_empty("a non-empty list of goals")
    )
    n_paired: int = 100  # n_paired, n_demos, horizon: config.validate_common, shared by every domain
    n_demos: int = 30
    horizon: int = 50


class GridParams(NamedTuple):
    """Arrays of the grid domain (built once per configuration; the fields ``tabular.tabular_domain`` reads)."""

    expert: TabularMDP  # 15^3 states, 27 actions, x(s) = the coordinates (1-based)
    expert_opt_mask: jax.Array  # [C, Sx, 27] bool: optimal actions for each goal (uniform tie-breaking)
    agent: TabularMDP  # 15^2 states, 9 actions, y(s) = the coordinates (1-based), d_0 uniform
    agent_opt_mask: jax.Array  # [C, Sy, 9] bool
    agent_goal: jax.Array  # [C] int32 true agent goal state
    psi_table: jax.Array  # [Sy, K] reward features of every agent state
    loss_table: jax.Array  # [C, Sy] policy loss L(g_c, g') for every candidate g'
    v_star: jax.Array  # [C, Sy] optimal value under the true reward (1 at the agent goal)


def validate(s: Settings) -> None:
    """The grid's cross-field rules on top of ``validate_common`` (which checks its Config's field rules)."""
    d = s.domain
    validate_common(
        s,
        d.n_paired if not s.experiment.sweep.n_paired else max(s.experiment.sweep.n_paired),
        d.n_demos,
        d.horizon,
    )
    if len(d.expert_shape) <= len(d.agent_shape) or tuple(d.expert_shape[: len(d.agent_shape)]) != tuple(
        d.agent_shape
    ):
        raise ConfigError(
            "domain.expert_shape",
            list(d.expert_shape),
            f"one more axis than domain.agent_shape={list(d.agent_shape)}, sharing its first axes",
        )
    goals = d.goals
    for g in goals:
        if (
            (not isinstance(g, tuple | list))
            or len(g) != len(d.expert_shape)
            or any(
                isinstance(v, bool) or (not isinstance(v, int)) or not 1 <= v <= n
                for v, n in zip(g, d.expert_shape, strict=False)
            )
        ):
            raise ConfigError(
                "domain.goals",
                list(g) if isinstance(g, tuple | list) else g,
                f"goals on the expert grid: {len(d.expert_shape)} integers in 1..n per axis "
                f"of {list(d.expert_shape)}",
            )
    labels = [condition_label(g) for g in goals]
    if len(set(labels)) != len(labels):
        raise ConfigError("domain.goals", [list(g) for g in goals], "no repeated goal (each goal is a table column)")
    if s.features.kind == "identity" and s.mapping.expectation not in ("mean", "density"):
        raise ConfigError("mapping.expectation", s.mapping.expectation, "mean or density")


def condition_label(goal) -> str:
    return "(" + ",".join(str(int(v)) for v in goal) + ")"


def _goals(s: Settings) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(g) for g in s.domain.goals)


def feature_map(kind: str, agent_features: np.ndarray, rbf_width: float) -> features.FeatureMap:
    """psi over the agent grid: onehot/rbf centres on the agent states (docs/design.md 3.2)."""
    return features.FeatureMap(jnp.asarray(agent_features, jnp.float32), jnp.asarray(rbf_width, jnp.float32))


def normalised_goal_values(coords: np.ndarray, gamma: float, n_sweeps: int) -> np.ndarray:
    """Vbar_g(s) = V_g(s) / max_s V_g for every goal g (V_g: n sweeps of value iteration, reward 1 at g), in closed
    form on this grid -> [S_goal, S] float64.

    With moves {-1, 0, 1}^d the fewest steps from s to g is the Chebyshev distance d(s, g), and the optimal
    policy for reward 1 at g goes there and stays; n sweeps of value iteration from V = 0 then give
    V_g(s) = sum_{d <= t < n} gamma^t = (gamma^d - gamma^n) / (1 - gamma) (0 where d >= n) and max_s V_g = V_g(g),
    so Vbar_g(s) = (gamma^d - gamma^n)+ / (1 - gamma^n). S value iterations cost O(S^2 n) (minutes at 60 x 60),
    this O(S^2); tests/test_metrics.py checks it against the value iterations.
    """
    cheb = np.zeros((coords.shape[0],) * 2, np.int64)
    for axis in range(coords.shape[1]):
        c = coords[:, axis].astype(np.int64)
        np.maximum(cheb, np.abs(c[:, None] - c[None, :]), out=cheb)
    gamma_n = float(gamma) ** int(n_sweeps)
    return np.maximum(float(gamma) ** cheb - gamma_n, 0.0) / (1.0 - gamma_n)


def _loss_tables(coords, goals, gamma, n_sweeps):
    vbar = normalised_goal_values(coords, gamma, n_sweeps)
    vbar = jnp.asarray(vbar, jax.dtypes.canonicalize_dtype(jnp.float64))  # float32 unless x64 is on
    return metrics.policy_loss_table(vbar, goals)


def build_params(s: Settings) -> GridParams:
    """Tables, optimal policies and the policy-loss look-up table of the grid (computed once)."""
    d = s.domain
    gamma = jnp.asarray(s.reirl.gamma, jnp.float32)
    ex_next, ex_coords, ex_stay = mdp.grid_next_state(tuple(d.expert_shape))
    ag_next, ag_coords, ag_stay = mdp.grid_next_state(tuple(d.agent_shape))
    goals = np.asarray(_goals(s), np.int64) - 1
    expert_goal = np.ravel_multi_index(tuple(goals.T), tuple(d.expert_shape)).astype(np.int32)
    agent_goal = np.ravel_multi_index(tuple(goals[:, : len(d.agent_shape)].T), tuple(d.agent_shape))
    agent_goal = agent_goal.astype(np.int32)
    expert = tabular.deterministic(ex_next, jnp.asarray(ex_coords + 1, jnp.float32), stay_action=ex_stay)
    ex_mask, _ = domain_tabular.goal_masks(expert, jnp.asarray(expert_goal), gamma, s.vi.n_sweeps)
    loss_table = _loss_tables(ag_coords, jnp.asarray(agent_goal), s.reirl.gamma, s.vi.n_sweeps)
    agent_features = (ag_coords + 1).astype(np.float32)
    fmap = feature_map(s.features.kind, agent_features, s.features.rbf_width)
    psi_table = jax.vmap(lambda y: features.psi(s.features.kind, fmap, y))(jnp.asarray(agent_features))
    # MCE IRL's model reads prob and d_0 in the reward features' dtype (float32 for one-hot).
    dtype = jnp.float32 if s.features.kind == "onehot" else psi_table.dtype
    agent = tabular.deterministic(ag_next, jnp.asarray(agent_features), stay_action=ag_stay, dtype=dtype)
    ag_mask, v_star = domain_tabular.goal_masks(agent, jnp.asarray(agent_goal), gamma, s.vi.n_sweeps)
    return GridParams(expert=expert, expert_opt_mask=ex_mask, agent=agent, agent_opt_mask=ag_mask,
                      agent_goal=jnp.asarray(agent_goal), psi_table=psi_table, loss_table=loss_table, v_star=v_star)


def build(s: Settings) -> Domain:
    """The grid world as a ``Domain`` (docs/design.md 4.1): ``tabular.tabular_domain`` with the grid's paired
    samples and metrics."""
    d = s.domain
    params = build_params(s)
    fmap = feature_map(s.features.kind, np.asarray(params.agent.state_features), s.features.rbf_width)
    n_agent = params.agent.n_states
    n_agent_dims = len(d.agent_shape)
    z_sizes = tuple(d.expert_shape[n_agent_dims:])
    horizon = d.horizon

    def paired_samples(p: GridParams, key, n_max):
        k_y, k_z = jax.random.split(key)
        y_idx = jax.random.randint(k_y, (n_max,), 0, n_agent, jnp.int32)
        z = jnp.stack(
            [
                jax.random.randint(k, (n_max,), 1, n + 1, jnp.int32)
                for k, n in zip(jax.random.split(k_z, len(z_sizes)), z_sizes, strict=True)
            ],
            axis=1,
        )
        y = p.agent.state_features[y_idx]
        return jnp.concatenate([y, z.astype(y.dtype)], axis=1), y

    def grid_metrics(p: GridParams, c, ev: domain_tabular.Evaluation):
        terminal = metrics.tied_mean(p.agent.state_features, ev.reward)
        true_reward = jax.nn.one_hot(p.agent_goal[c], n_agent, dtype=ev.reward.dtype)
        classic = metrics.policy_loss_classic(p.agent.table, true_reward, p.v_star[c], ev.policy, ev.gamma)
        final = tabular.final_states(p.agent, ev.policy, horizon)
        out = {
            "policy_loss_1e-2": 100.0 * metrics.policy_loss(p.loss_table[c], ev.reward),
            "policy_loss_classic": classic,
            "terminal_share": jnp.mean(ev.ties[final]),
        }
        for i, axis in enumerate("xyzw"[:n_agent_dims]):
            out[f"terminal_{axis}"] = terminal[i]
        return out

    def unpaired_samples(p: GridParams, k_x, k_y, m):
        # Expert and learner states drawn uniformly (with replacement), each from its own key: unpaired.
        x = p.expert.state_features[jax.random.randint(k_x, (m,), 0, p.expert.state_features.shape[0], jnp.int32)]
        y = p.agent.state_features[jax.random.randint(k_y, (m,), 0, p.agent.state_features.shape[0], jnp.int32)]
        return x, y

    return domain_tabular.tabular_domain(
        s, name="grid3d2d", params=params, condition_labels=tuple(condition_label(g) for g in _goals(s)),
        feature_map=fmap, paired_samples=paired_samples, metrics_of=grid_metrics)._replace(
            unpaired_samples=unpaired_samples)


# The paper's task (sec. IV-A): a 15^3 expert grid over a 15^2 agent grid, its three goals and Table III's sweep.
PAPER_SHAPES = ((15, 15, 15), (15, 15))
PAPER_GOALS = ((7, 7, 7), (12, 12, 3), (12, 12, 12))
PAPER_SWEEP_GOAL = (12, 12, 12)
PAPER_SWEEP = (10, 25, 50, 100, 150, 200)
NOTE_LOSS = ("at the paper's sizes LinearRegression (jaxal's addition, as in sec. IV-C) scores as Optimal does "
             "because the grid's true map is linear: the agent's (x, y) are the expert's first two coordinates, so "
             "least squares on the paired samples recovers it exactly and the mapped demonstrations are the "
             "expert's projected onto the agent's plane; Proposed's kernel estimate of the same map is close but not "
             "exact, hence its small loss. Random is REIRL given random-walk demonstrations, which carry no goal: "
             "the lower bound.")
NOTE_TERMINAL = ("the terminal state is the state of highest estimated reward (ties averaged); Optimal and "
                 "LinearRegression sit on the goal for the reason under Table I, and Random's reward, learned from "
                 "goal-less random walks, peaks wherever those walks linger, not at the goal.")
NOTE_SWEEP = ("in the paper the loss falls from 10 to 50 paired samples and levels off after; its column 100 is "
              "Table I's setting at (12,12,12) run again (1.59 there against 1.83 in Table I), a measure of the "
              "paper's own run-to-run spread.")


NOTE_UNPAIRED = ("beyond the paper: Proposed (OT) fits LSCDE on the paired samples plus the pairs of a fused "
                 "Gromov-Wasserstein coupling of the unpaired ones, the paired samples as anchors (docs/alignment.md); "
                 "Proposed ignores the unpaired samples, so its columns repeat across the groups. Couplings that "
                 "did not converge are counted in results.json (summary.coupling_not_converged).")


def _paper_task(s: Settings) -> bool:
    d = s.domain
    return (tuple(d.expert_shape), tuple(d.agent_shape)) == PAPER_SHAPES


def _paper_columns(s: Settings) -> dict:
    """The run's table conditions that are the paper's task -> the paper's column (``PaperRef.columns``)."""
    if not _paper_task(s):
        return {}
    goals = _goals(s)
    if s.experiment.sweep.n_paired is None:
        return {condition_label(g): condition_label(g) for g in goals if tuple(g) in PAPER_GOALS}
    # The labels of jaxal.runner.condition_labels: the swept number alone for one goal, else goal and number.
    single = len(goals) == 1
    return {(str(n) if single else f"{condition_label(g)} n_paired={n}"): str(n)
            for g in goals if tuple(g) == PAPER_SWEEP_GOAL for n in s.experiment.sweep.n_paired if n in PAPER_SWEEP}


def tables(s: Settings) -> list:
    """Table I (policy loss) and Table II (terminal state); a sweep writes its own table (Table III). Each is
    shown beside the paper's where the run's conditions are the paper's (``jaxal.paper``)."""
    loss = ("policy_loss_1e-2", "policy_loss_classic")
    axes = tuple(f"terminal_{a}" for a in "xyzw"[: len(s.domain.agent_shape)])
    columns = _paper_columns(s)
    if s.experiment.sweep.n_unpaired is not None:
        # Beyond the paper (docs/alignment.md): Table III's sweep crossed with unpaired samples, one column group
        # per number of unpaired samples (conditions "<n_paired> n_unpaired=<m>", jaxal.runner.condition_labels).
        goals = ", ".join(condition_label(g) for g in _goals(s))
        return [TableSpec(s.experiment.name, "Table III with unpaired samples: policy loss L [1e-2] for the number "
                          f"of paired samples and of unpaired samples per space (goal {goals})", loss[:1], {}, 2,
                          note=NOTE_UNPAIRED)]
    if s.experiment.sweep.n_paired is not None:
        # Table III's layout: one column per number of paired samples, mean and sd rows, one metric per table.
        goals = ", ".join(condition_label(g) for g in _goals(s))
        return [
            TableSpec(s.experiment.name, f"Table III: policy loss L [1e-2] for the number of paired samples "
                      f"(goal {goals})", loss[:1], {}, 2, paper=PaperRef("III", columns), note=NOTE_SWEEP),
            TableSpec(f"{s.experiment.name}_classic", "Policy loss (classical form, V*-V^pi over max V*) for the "
                      "number of paired samples", loss[1:], {}, 4,
                      note="jaxal's addition: the classical policy loss, which the paper does not report."),
        ]
    return [
        TableSpec("table1", "Table I: policy loss L [1e-2]", loss[:1], {}, 2, paper=PaperRef("I", columns),
                  note=NOTE_LOSS),
        TableSpec("table1_classic", "Policy loss (classical form, V*-V^pi over max V*)", loss[1:], {}, 4,
                  note="jaxal's addition: the classical policy loss, which the paper does not report."),
        TableSpec("table2", "Table II: terminal state (state of highest estimated reward)", axes,
                  {a: a.split("_")[1] for a in axes}, 1, paper=PaperRef("II", columns), note=NOTE_TERMINAL),
    ]


def figures(res, domain: Domain, s: Settings, out_dir: str) -> None:
    """Fig. 2: mean over repetitions of the normalised estimated reward theta^T psi / max|.|, per goal, on one
    colour scale (one labelled colour bar), integer ticks on the grid's cells."""
    import os

    if len(s.domain.agent_shape) != 2:
        return
    methods = list(s.experiment.methods)
    psi_table = np.asarray(domain.params.psi_table, np.float64)
    if s.experiment.sweep.n_unpaired is not None:
        _unpaired_figure(res, s, out_dir)
        return
    if s.experiment.sweep.n_paired is not None:
        _sweep_figure(res, s, out_dir)
        return
    method = methods.index("Proposed") if "Proposed" in methods else 0
    theta = res.theta[:, method, 0]  # [C, R, K]
    reward = theta @ psi_table.T  # [C, R, S]
    scale = np.max(np.abs(reward), axis=-1, keepdims=True)
    mean_reward = np.mean(np.where(scale > 0, reward / np.where(scale > 0, scale, 1.0), 0.0), axis=1)
    goals = _goals(s)
    nx, ny = s.domain.agent_shape
    images = [mean_reward[ci].reshape(nx, ny).T for ci in range(len(goals))]  # rows = y, columns = x
    vmin, vmax = jfig.shared_limits(images)
    fig = new_figure(figsize=(3.3 * len(goals) + 1.2, 3.7), layout="constrained")
    axes = fig.subplots(1, len(goals), squeeze=False, sharey=True)
    for ci, ax in enumerate(axes[0]):
        im = ax.imshow(images[ci], origin="lower", extent=(0.5, nx + 0.5, 0.5, ny + 0.5), cmap="viridis",
                       vmin=vmin, vmax=vmax)
        ax.plot(goals[ci][0], goals[ci][1], marker="x", color="red", markersize=10, mew=2, ls="none",
                label="true goal (x, y)")
        ax.set_title(f"goal {condition_label(goals[ci])}")
        ax.set_xlabel("x")
        jfig.integer_ticks(ax)
    axes[0][0].set_ylabel("y")
    axes[0][0].legend(loc="lower left", fontsize=8)
    jfig.shared_colorbar(fig, im, axes, "mean normalised reward")
    fig.suptitle(f"Fig. 2: mean estimated reward ({methods[method]}, {s.experiment.n_reps} repetitions; "
                 "each normalised by its max |R_hat|)")
    save_figure(fig, os.path.join(out_dir, f"fig2_reward.{s.experiment.figure_format}"))


def _paper_sweep_axes(ax, s: Settings, sweep, label: str) -> None:
    """The paper's Table III (mean and sd bars) where the run is the paper's task, and the sweep's axes: log x with
    the sweep values themselves as ticks, not powers of ten."""
    from jaxal import paper

    cells = [(n, paper.lookup("III", "Proposed", str(n), "policy_loss_1e-2")) for n in sweep]
    cells = [(n, c) for n, c in cells if c is not None]
    if _paper_task(s) and PAPER_SWEEP_GOAL in _goals(s) and cells:
        ax.errorbar([n for n, _ in cells], [c.mean for _, c in cells], yerr=[c.sd for _, c in cells], fmt="s",
                    color="black", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_xticks(sweep, [str(n) for n in sweep])
    ax.minorticks_off()
    ax.set_xlabel("number of paired samples")
    ax.set_ylabel("policy loss L [1e-2]")


def _sweep_figure(res, s: Settings, out_dir: str) -> None:
    """Policy loss against the number of paired samples, mean with an sd band, log x-axis (Table III); the paper's
    Table III beside it (mean and sd bars) where the run is the paper's task."""
    import os

    sweep = np.asarray(s.experiment.sweep.n_paired)
    loss = res.metrics["policy_loss_1e-2"]  # [C, M, S, R]
    fig = new_figure(figsize=(6.0, 4.0), layout="constrained")
    ax = fig.subplots()
    for ci, goal in enumerate(_goals(s)):
        for mi, method in enumerate(s.experiment.methods):
            mean, sd = loss[ci, mi].mean(axis=-1), loss[ci, mi].std(axis=-1, ddof=1 if loss.shape[-1] > 1 else 0)
            (line,) = ax.plot(sweep, mean, marker="o", label=f"{method} {condition_label(goal)}")
            ax.fill_between(sweep, mean - sd, mean + sd, alpha=0.25, color=line.get_color())
    _paper_sweep_axes(ax, s, sweep, f"paper, Table III {condition_label(PAPER_SWEEP_GOAL)} (mean, sd)")
    ax.set_title(f"Table III: policy loss vs paired samples (mean, sd band, {loss.shape[-1]} reps)")
    ax.legend(fontsize=8)
    save_figure(fig, os.path.join(out_dir, f"fig_table3.{s.experiment.figure_format}"))


def _unpaired_figure(res, s: Settings, out_dir: str) -> None:
    """Policy loss against the number of paired samples, one line per number of unpaired samples for each method
    that couples (one line for the others, which ignore them), mean with an sd band; the paper's Table III
    (paired samples only) beside it where the run is the paper's task."""
    import os

    from jaxal.core import methods as method_table

    # The batch's sweep points (jaxal.engine.plan.sweep_points with an unpaired sweep), n_unpaired outer.
    sweep, unpaired = s.experiment.sweep.n_paired, s.experiment.sweep.n_unpaired
    assert sweep is not None and unpaired is not None
    points = [(n, m) for m in unpaired for n in sweep]
    loss = res.metrics["policy_loss_1e-2"]  # [C, M, S, R]
    fig = new_figure(figsize=(6.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for ci, goal in enumerate(_goals(s)):
        for mi, method in enumerate(s.experiment.methods):  # REIRL's rows (the first ones, jaxal.engine.plan)
            coupled = method_table.TABLE[method].coupled
            for m in unpaired if coupled else unpaired[:1]:
                idx = [i for i, (_, u) in enumerate(points) if u == m]
                n = np.asarray([points[i][0] for i in idx])
                v = loss[ci, mi][idx]
                mean, sd = v.mean(axis=-1), v.std(axis=-1, ddof=1 if v.shape[-1] > 1 else 0)
                label = f"{method}, {m} unpaired" if coupled else method
                (line,) = ax.plot(n, mean, marker="o", label=f"{label} {condition_label(goal)}")
                ax.fill_between(n, mean - sd, mean + sd, alpha=0.15, color=line.get_color())
    _paper_sweep_axes(ax, s, sweep, "paper, Table III, paired only (mean, sd)")
    ax.set_title(f"Table III with unpaired samples (mean, sd band, {loss.shape[-1]} reps)")
    ax.legend(fontsize=7)
    save_figure(fig, os.path.join(out_dir, f"fig_table3_unpaired.{s.experiment.figure_format}"))


SPEC = DomainSpec(name="grid3d2d", Config=Config, validate=validate, build=build, tables=tables, figures=figures)
