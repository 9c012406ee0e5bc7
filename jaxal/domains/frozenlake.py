"""An expert on a metric grid, a learner on gymnasium's slippery FrozenLake (docs/gymnasium.md).

Expert: the lake's cells seen as positions in metres in a rotated and scaled frame, x = cell_m R(angle) (col,
n_rows - 1 - row); five deterministic moves (stay, left, down, right, up) that never enter a hole (the move stays
put); reward 1 at the goal cell. Learner: ``FrozenLake-v1`` (``map_name``, ``is_slippery``) through
``jaxal.from_gymnasium``: 4 actions whose outcomes slip to either side with probability 1/3 each, holes and the
lake's own goal G absorbing; features y = (row, col), reward features psi(y) (one-hot by default). The learner's
ground truth for goal g is "reach g": the episode ends at g as it ends at G, so the task's model is the environment
with g absorbing (``goal_absorbing``), reward 1 in g. That model gives the optimal policy and its demonstrations
(the Optimal baseline: a walk that reaches g stays there, as the expert's do), V*, the policy-loss table and the
classical loss; the success rate P(g is reached within ``eval_steps`` steps from the environment's start cell) is
computed exactly under the environment's dynamics (tests/test_frozenlake.py rolls the learned policies out with
``env.step`` as well). REIRL's samples and the Random baseline use the environment as it is: they know no goal. The
learner's forward RL on R_hat plans "reach the terminal state" (argmax R_hat), its episode ending there. Paired
samples: a cell drawn uniformly, seen by both (x in metres, y = (row, col)). Demonstrations, REIRL's samples and the
baselines start uniformly on the cells that are neither holes nor G.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import gym as jgym
from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import features, mdp, metrics, tabular
from jaxal.core.tabular import TabularMDP
from jaxal.domains import tabular as domain_tabular
from jaxal.domains.base import Domain, DomainSpec, TableSpec

MAPS = ("4x4", "8x8")
# The expert's moves (d_row, d_col); index 0 stays, the others are FrozenLake's LEFT, DOWN, RIGHT, UP.
EXPERT_MOVES = np.array([(0, 0), (0, -1), (1, 0), (0, 1), (-1, 0)])


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of the FrozenLake domain (configs/domain/frozenlake.yaml)."""

    name: str = "frozenlake"
    map_name: str = rules.field("8x8", rules.one_of(MAPS))
    is_slippery: bool = True
    goals: tuple[Any, ...] = rules.field(  # (row, col) from 0, on the map and not a hole: validate
        ((0, 7), (4, 0), (5, 7)), rules.non_empty("a non-empty list of goals")
    )
    expert_cell_m: float = rules.field(0.5, rules.Rule(lambda v: rules.real_in(v, 1e-3, 1e3),
                                                       "a number in [0.001, 1000] (metres per cell)"))
    expert_angle_deg: float = rules.field(30.0, rules.Rule(lambda v: rules.real_in(v, -360.0, 360.0),
                                                           "a number in [-360, 360] (degrees)"))
    eval_steps: int = rules.field(100, rules.at_least(1))  # FrozenLake-v1's own episode limit
    n_paired: int = 60
    n_demos: int = 30
    horizon: int = 40


def lake(map_name: str) -> np.ndarray:
    """The map's cells as bytes [n_rows, n_cols] (b"S", b"F", b"H", b"G"), gymnasium's own ``desc``."""
    from gymnasium.envs.toy_text.frozen_lake import MAPS as GYM_MAPS

    return np.asarray([list(row) for row in GYM_MAPS[map_name]], dtype="S1")


def make_env(d: Config):
    """The learner's gymnasium environment."""
    import gymnasium

    return gymnasium.make("FrozenLake-v1", map_name=d.map_name, is_slippery=bool(d.is_slippery))


def validate(s: Settings) -> None:
    """The cross-field rules on top of ``validate_common``: goals on the map, not on a hole, no repeats."""
    d = s.domain
    sweep = s.experiment.sweep.n_paired
    validate_common(s, max(sweep) if sweep else d.n_paired, d.n_demos, d.horizon)
    if importlib.util.find_spec("gymnasium") is None:
        raise ConfigError("domain", d.name, "needs the gymnasium package (pip install 'gymnasium>=1.0')")
    cells = lake(d.map_name)
    n_rows, n_cols = cells.shape
    for g in d.goals:
        ok = (isinstance(g, tuple | list) and len(g) == 2
              and all(isinstance(v, int) and not isinstance(v, bool) for v in g)
              and 0 <= g[0] < n_rows and 0 <= g[1] < n_cols)
        if not ok:
            raise ConfigError("domain.goals", list(g) if isinstance(g, tuple | list) else g,
                              f"goals [row, col] on the {d.map_name} map: integers from 0 to {n_rows - 1}, "
                              f"{n_cols - 1}")
        if cells[g[0], g[1]] == b"H":
            raise ConfigError("domain.goals", list(g), f"a cell of the {d.map_name} map that is not a hole")
    labels = [condition_label(g) for g in d.goals]
    if len(set(labels)) != len(labels):
        raise ConfigError("domain.goals", [list(g) for g in d.goals], "no repeated goal (each goal is a table column)")


def condition_label(goal) -> str:
    return "(" + ",".join(str(int(v)) for v in goal) + ")"


class LakeParams(NamedTuple):
    """Arrays of the FrozenLake domain (built once per configuration; the fields ``tabular.tabular_domain`` reads)."""

    expert: TabularMDP  # [S, 5] deterministic moves, x(s) = positions in metres, walks start on sample starts
    expert_opt_mask: jax.Array  # [C, S, 5] bool
    agent: TabularMDP  # the environment's successor lists [S, 4, B], y(s) = (row, col), walks start on sample starts
    agent_opt_mask: jax.Array  # [C, S, 4] bool optimal learner actions for "reach g" (g absorbing)
    agent_goal: jax.Array  # [C] int32
    psi_table: jax.Array  # [S, K]
    loss_table: jax.Array  # [C, S] policy loss L(g_c, g') for every candidate g' ("reach g'", g' absorbing)
    v_star: jax.Array  # [C, S] optimal values of "reach g_c" (g_c absorbing)
    start: jax.Array  # [S] the environment's start distribution d_0 (the success rate's)


def expert_positions(cells: np.ndarray, cell_m: float, angle_deg: float) -> np.ndarray:
    """Each cell's position in metres in the expert's frame -> float32[S, 2] (C order over (row, col))."""
    n_rows, n_cols = cells.shape
    rows, cols = np.divmod(np.arange(n_rows * n_cols), n_cols)
    east_north = np.stack([cols, n_rows - 1 - rows], axis=1).astype(np.float64)
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return (cell_m * east_north @ rot.T).astype(np.float32)


def expert_next_state(cells: np.ndarray) -> np.ndarray:
    """The expert's deterministic moves int32[S, 5]: clipped at the border, a move into a hole stays put."""
    n_rows, n_cols = cells.shape
    rows, cols = np.divmod(np.arange(n_rows * n_cols), n_cols)
    r2 = np.clip(rows[:, None] + EXPERT_MOVES[None, :, 0], 0, n_rows - 1)
    c2 = np.clip(cols[:, None] + EXPERT_MOVES[None, :, 1], 0, n_cols - 1)
    dest = r2 * n_cols + c2
    hole = (cells.reshape(-1) == b"H")[dest]
    return np.where(hole, np.arange(n_rows * n_cols)[:, None], dest).astype(np.int32)


def goal_absorbing(m: TabularMDP, goal) -> TabularMDP:
    """The task model of "reach ``goal``" (an int32 state): the learner's MDP with the episode ending at the goal.

    Without it an optimal learner on the slippery lake cannot stay at a goal that is not terminal (every move slips
    away with probability 1/3 or more), so "reward 1 in g" would reward re-visiting g, not reaching it.
    """
    return tabular.absorbing_at(m, jnp.arange(m.n_states) == goal)


@functools.partial(jax.jit, static_argnames=("n_sweeps",))
def reach_optimal(m: TabularMDP, goals: jax.Array, gamma: jax.Array, n_sweeps: int):
    """Optimal actions and values of "reach g" (reward 1 in g, g absorbing) for each goal g -> ([G, S, A], [G, S])."""

    def one(g):
        out, q = tabular.optimal_q(goal_absorbing(m, g), jax.nn.one_hot(g, m.n_states), gamma, n_sweeps, 0.0)
        return mdp.near_optimal_actions(q), out.values

    return jax.lax.map(one, goals)


def planning_model(p: LakeParams, reward: jax.Array) -> TabularMDP:
    """The model forward RL on R_hat plans in (Algorithm 1, line 6): the learner's estimate of the task is "reach
    the terminal state", the cell(s) of highest R_hat (Table II), where its episode ends as the true task's ends
    at g. FrozenLake has no stay action: the lowest tied index wins."""
    return tabular.absorbing_at(p.agent, metrics.argmax_ties(reward))


def build_params(s: Settings) -> LakeParams:
    """The expert's and the learner's tables, optimal policies and policy-loss tables (computed once)."""
    d = s.domain
    gamma = jnp.asarray(s.reirl.gamma, jnp.float32)
    cells = lake(d.map_name)
    n_cols = cells.shape[1]
    model = jgym.from_gymnasium(make_env(d))
    flat = cells.reshape(-1)
    goals = np.asarray([int(r) * n_cols + int(c) for r, c in d.goals], np.int32)
    walkable = ~np.isin(flat, [b"H", b"G"])
    sample_start = jnp.asarray(walkable / walkable.sum(), jnp.float32)
    expert = tabular.deterministic(expert_next_state(cells), jnp.asarray(
        expert_positions(cells, d.expert_cell_m, d.expert_angle_deg)), sample_start, stay_action=0)
    ex_mask, _ = domain_tabular.goal_masks(expert, jnp.asarray(goals), gamma, s.vi.n_sweeps)
    rows, cols = np.divmod(np.arange(flat.size), n_cols)
    agent_features = np.stack([rows, cols], axis=1).astype(np.float32)
    agent = TabularMDP(jnp.asarray(model.next_state), jnp.asarray(model.prob), jnp.asarray(agent_features),
                       sample_start, jnp.asarray(-1, jnp.int32))
    ag_mask, v_star = reach_optimal(agent, jnp.asarray(goals), gamma, s.vi.n_sweeps)
    # Vbar_g' = V_g' / max V_g' of "reach g'" for every candidate goal g' (the paper's policy loss, sec. IV-A-2).
    _, v_all = reach_optimal(agent, jnp.arange(flat.size, dtype=jnp.int32), gamma, s.vi.n_sweeps)
    vbar = v_all / jnp.max(v_all, axis=1, keepdims=True)
    fmap = feature_map(agent_features, s.features.rbf_width)
    psi_table = jax.vmap(lambda y: features.psi(s.features.kind, fmap, y))(jnp.asarray(agent_features))
    return LakeParams(expert=expert, expert_opt_mask=ex_mask, agent=agent, agent_opt_mask=ag_mask,
                      agent_goal=jnp.asarray(goals), psi_table=psi_table,
                      loss_table=metrics.policy_loss_table(vbar, jnp.asarray(goals)), v_star=v_star,
                      start=jnp.asarray(model.initial, jnp.float32))


def feature_map(agent_features: np.ndarray, rbf_width: float) -> features.FeatureMap:
    """psi over the lake: onehot/rbf centres on the cells (row, col)."""
    return features.FeatureMap(jnp.asarray(agent_features, jnp.float32), jnp.asarray(rbf_width, jnp.float32))


def build(s: Settings) -> Domain:
    """The FrozenLake domain as a ``Domain``: ``tabular.tabular_domain`` with the lake's paired samples, its task
    models ("reach g") and its metrics."""
    d = s.domain
    params = build_params(s)
    fmap = feature_map(np.asarray(params.agent.state_features), s.features.rbf_width)
    n_states = params.agent.n_states
    eval_steps = d.eval_steps

    def paired_samples(p: LakeParams, key, n_max):
        idx = jax.random.randint(key, (n_max,), 0, n_states, jnp.int32)
        return p.expert.state_features[idx], p.agent.state_features[idx]

    def lake_metrics(p: LakeParams, c, ev: domain_tabular.Evaluation):
        terminal = metrics.tied_mean(p.agent.state_features, ev.reward)
        true_reward = jax.nn.one_hot(p.agent_goal[c], n_states, dtype=ev.reward.dtype)
        task = goal_absorbing(p.agent, p.agent_goal[c])
        classic = metrics.policy_loss_classic_stochastic(task.next_state, task.prob, true_reward, p.v_star[c],
                                                         ev.policy, ev.gamma)
        success = metrics.success_probability(p.agent.next_state, p.agent.prob, ev.policy, p.start,
                                              p.agent_goal[c], eval_steps)
        return {
            "policy_loss_1e-2": 100.0 * metrics.policy_loss(p.loss_table[c], ev.reward),
            "policy_loss_classic": classic,
            "success_rate": success,
            "terminal_row": terminal[0],
            "terminal_col": terminal[1],
        }

    return domain_tabular.tabular_domain(
        s, name="frozenlake", params=params, condition_labels=tuple(condition_label(g) for g in d.goals),
        feature_map=fmap, paired_samples=paired_samples, metrics_of=lake_metrics, uniform_starts=False,
        planning_model=planning_model,
        # The Optimal baseline: the optimal policy of "reach g" in its own model, a walk that ends at g.
        optimal_model=lambda p, c: goal_absorbing(p.agent, p.agent_goal[c]))


# The domain is beyond the paper, so its tables have no paper values; the reading says why two rows agree.
NOTE = ("a domain beyond the paper (no paper values). The expert's positions are a rotated and scaled copy of the "
        "learner's (row, col), an affine map, so LinearRegression recovers it exactly; Random is REIRL given "
        "random walks, which carry no goal: the lower bound.")


def tables(s: Settings) -> list:
    """Policy loss (the paper's and the classical form), the success rate under the environment's dynamics, and
    the terminal state; a sweep writes one policy-loss table per metric."""
    if s.experiment.sweep.n_paired is not None:
        return [
            TableSpec(s.experiment.name, "FrozenLake: policy loss L [1e-2] for the number of paired samples",
                      ("policy_loss_1e-2",), {}, 2),
            TableSpec(f"{s.experiment.name}_success", "FrozenLake: success rate for the number of paired samples",
                      ("success_rate",), {}, 3),
        ]
    return [
        TableSpec("table1", "FrozenLake: policy loss L [1e-2] (stochastic model)", ("policy_loss_1e-2",), {}, 2,
                  note=NOTE),
        TableSpec("table1_classic", "Policy loss (classical form, V*-V^pi over max V*, stochastic model)",
                  ("policy_loss_classic",), {}, 4),
        TableSpec("table_success", f"Success rate: P(goal reached within {s.domain.eval_steps} steps from the "
                  "start cell) under FrozenLake's own dynamics", ("success_rate",), {}, 3),
        TableSpec("table2", "Terminal state (cell of highest estimated reward)", ("terminal_row", "terminal_col"),
                  {"terminal_row": "row", "terminal_col": "col"}, 1),
    ]


# FrozenLake's actions as arrows (d_col, d_row): LEFT, DOWN, RIGHT, UP.
ARROWS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)], np.float64)


def figures(res, domain: Domain, s: Settings, out_dir: str) -> None:
    """``fig_lake``: per goal, the learned reward over the lake (the mean over repetitions of R_hat / max|R_hat|,
    one colour scale) with the greedy policy's arrows (the action most repetitions chose; none on holes and G,
    where the episode ends), the holes, S and G lettered and the goal marked. Proposed's rows (else the first
    method's), at the largest number of paired samples of a sweep."""
    import os

    from matplotlib.patches import Rectangle

    from jaxal import figures as jfig
    from jaxal.io import new_figure, save_figure

    methods = list(s.experiment.methods)
    mi = methods.index("Proposed") if "Proposed" in methods else 0
    cells = lake(s.domain.map_name)
    n_rows, n_cols = cells.shape
    reward = np.asarray(res.learned["R_hat"][:, mi, -1], np.float64)  # [C, R, S]
    policy = np.asarray(res.learned["greedy_policy"][:, mi, -1])  # [C, R, S]
    scale = np.max(np.abs(reward), axis=-1, keepdims=True)
    mean = np.mean(np.where(scale > 0, reward / np.where(scale > 0, scale, 1.0), 0.0), axis=1)
    images = [m.reshape(n_rows, n_cols) for m in mean]
    vmin, vmax = jfig.shared_limits(images)
    goals = list(s.domain.goals)
    flat = cells.reshape(-1)
    ends = np.isin(flat, [b"H", b"G"])
    rows, cols = np.divmod(np.arange(flat.size), n_cols)
    fig = new_figure(figsize=(3.4 * len(goals) + 1.2, 3.9), layout="constrained")
    axes = fig.subplots(1, len(goals), squeeze=False, sharey=True)
    for ci, ax in enumerate(axes[0]):
        im = ax.imshow(images[ci], cmap="viridis", vmin=vmin, vmax=vmax,
                       extent=(-0.5, n_cols - 0.5, n_rows - 0.5, -0.5))
        votes = np.apply_along_axis(lambda a: np.bincount(a, minlength=len(ARROWS)), 0, policy[ci])  # [4, S]
        action = np.argmax(votes, axis=0)
        keep = ~ends
        d = ARROWS[action[keep]]
        ax.quiver(cols[keep], rows[keep], d[:, 0], d[:, 1], angles="xy", scale_units="xy", scale=2.2,
                  pivot="middle", color="white", width=0.012)
        for r, c in zip(*np.nonzero(np.isin(cells, [b"H", b"S", b"G"])), strict=True):  # in the cell's corner
            ax.text(c - 0.42, r - 0.4, cells[r, c].decode(), ha="left", va="top", fontsize=7, fontweight="bold",
                    color="white", bbox={"boxstyle": "square,pad=0.1", "fc": "black", "ec": "none"})
        ax.add_patch(Rectangle((goals[ci][1] - 0.5, goals[ci][0] - 0.5), 1, 1, fill=False, ec="red", lw=2.5,
                               label="goal of this condition"))
        ax.set_title(f"goal {condition_label(goals[ci])}")
        ax.set_xlabel("column")
        jfig.integer_ticks(ax)
    axes[0][0].set_ylabel("row")
    fig.legend(*axes[0][0].get_legend_handles_labels(), loc="outside lower center", fontsize=7)
    jfig.shared_colorbar(fig, im, axes, "mean normalised reward")
    sweep = s.experiment.sweep.n_paired
    fig.suptitle(f"FrozenLake {s.domain.map_name}: learned reward and greedy policy ({methods[mi]}, "
                 f"{s.experiment.n_reps} repetitions{f', {max(sweep)} paired samples' if sweep else ''})\n"
                 "arrows: the greedy action most repetitions chose; H hole, S start, G the lake's goal",
                 fontsize=9)
    save_figure(fig, os.path.join(out_dir, f"fig_lake.{s.experiment.figure_format}"))


SPEC = DomainSpec(name="frozenlake", Config=Config, validate=validate, build=build, tables=tables, figures=figures)
