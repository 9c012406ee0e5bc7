"""A domain that is not in the paper, solved with jaxal's public API only.

The expert walks a 2D grid (9 actions: moves in {-1, 0, 1}^2) and is seen through its grid coordinates x. The
learner lives on the same lattice but with different dynamics (5 actions: stay, or one step N/E/S/W) and sees
itself through different features: its coordinates rotated by 30 degrees, scaled by 0.5 and shifted,

    y = 0.5 R(30 deg) (i, j) + (3, -1).

The learner never sees the expert's coordinates of its own states; it only gets a few paired samples (x^c, y^c)
of corresponding states, and the expert's demonstrations in x. Algorithm 1 (``jaxal.apprenticeship``) fits
LSCDE p(y|x) on the pairs, maps the demonstrations into the learner's space (eq. 7), estimates a reward on the
learner's states with REIRL, and plans with value iteration. Success: the learner's reward peaks at the
expert's goal and its greedy policy walks there from every state.

    python examples/custom_domain.py                 # the defaults below, 5 seeds in one vmapped call
    python examples/custom_domain.py --seeds 20 --n-pairs 30
"""

from __future__ import annotations

import argparse
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxal

ANGLE = np.deg2rad(30.0)
SCALE = 0.5
SHIFT = np.array([3.0, -1.0])


class Problem(NamedTuple):
    """One instance: the paired samples, the demonstrations and the learner's MDP."""

    x_pairs: jax.Array  # [n_pairs, 2] expert coordinates of the paired states
    y_pairs: jax.Array  # [n_pairs, 2] learner features of the same states
    demos_x: jax.Array  # [n_demos, horizon, 2] expert demonstrations in expert coordinates
    learner: jaxal.TabularMDP  # the learner's MDP (S = size^2 states, 5 actions)
    true_goal: jax.Array  # int32 [] the learner's state at the expert's goal


def learner_features(coords: np.ndarray) -> np.ndarray:
    """y = SCALE R(ANGLE) c + SHIFT for 1-based lattice coordinates c [..., 2]."""
    rot = np.array([[np.cos(ANGLE), -np.sin(ANGLE)], [np.sin(ANGLE), np.cos(ANGLE)]])
    return SCALE * coords @ rot.T + SHIFT


def compass_grid(size: int) -> jaxal.TabularMDP:
    """The learner's MDP: a size x size grid with actions stay, +i, -i, +j, -j (walls: stay)."""
    coords = np.stack(np.unravel_index(np.arange(size * size), (size, size)), axis=1)
    moves = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]])
    dest = np.clip(coords[:, None, :] + moves[None], 0, size - 1)
    next_state = np.ravel_multi_index((dest[..., 0], dest[..., 1]), (size, size))
    return jaxal.tabular_mdp(next_state, learner_features(coords + 1.0), stay_action=0)


def make_problem(key: jax.Array, *, size: int = 10, goal=(7, 3), n_pairs: int = 60, n_demos: int = 20,
                 horizon: int = 30) -> Problem:
    """Draw the paired samples and the expert's demonstrations (sizes are static keywords)."""
    expert = jaxal.grid_mdp((size, size))  # 9 actions; state features = 1-based coordinates
    learner = compass_grid(size)
    goal_state = (goal[0] - 1) * size + (goal[1] - 1)  # C order, the same lattice for both
    k_pairs, k_demos = jax.random.split(key)
    # Paired samples: states drawn uniformly, seen by the expert as x and by the learner as y.
    states = jax.random.choice(k_pairs, size * size, (n_pairs,), replace=False)  # distinct states
    x_pairs, y_pairs = expert.state_features[states], learner.state_features[states]
    # The expert: optimal for reward 1 at its goal, from uniform random starts (d_0 of grid_mdp).
    expert_plan = jaxal.solve(expert, jax.nn.one_hot(goal_state, size * size), gamma=0.98, n_sweeps=200)
    demos = jaxal.sample_trajectories(k_demos, expert, n=n_demos, horizon=horizon, policy=expert_plan.policy)
    return Problem(x_pairs, y_pairs, expert.state_features[demos], learner, jnp.int32(goal_state))


def greedy_reaches(learner: jaxal.TabularMDP, policy: jax.Array, goal: jax.Array, n_steps: int) -> jax.Array:
    """Share of start states from which the greedy policy is at ``goal`` after ``n_steps`` steps (a deterministic
    policy in a deterministic MDP: the walk from each state does not depend on the key)."""
    walks = jaxal.sample_trajectories(jax.random.key(0), learner, n=learner.n_states, horizon=n_steps + 1,
                                      policy=policy, starts=jnp.arange(learner.n_states))
    return jnp.mean(walks[:, -1] == goal)


def solve_one(key: jax.Array, *, size: int = 10, goal=(7, 3), n_pairs: int = 60, n_demos: int = 20,
              horizon: int = 30, n_samples: int = 500, n_iters: int = 300, n_sweeps: int = 300,
              expectation: str = "mean", mask_heldout_centres: bool = True) -> dict:
    """One seed end to end: the problem, Algorithm 1, and what it recovered (pure; vmap over keys)."""
    k_problem, k_solve = jax.random.split(key)
    prob = make_problem(k_problem, size=size, goal=goal, n_pairs=n_pairs, n_demos=n_demos, horizon=horizon)
    features = jaxal.onehot_features(prob.learner.state_features)
    res = jaxal.apprenticeship(
        k_solve, (prob.x_pairs, prob.y_pairs), prob.demos_x, prob.learner, features,
        # x and y have different scales (spacing 1 vs 0.5), and eq. 5 uses one sigma for both: standardise.
        # With every paired sample a kernel centre, the reference CV drives lambda to the top of its grid
        # (docs/design.md 3.1); here that loses the goal by one cell in about 1 seed of 10 (measured: 9/10 with 60
        # pairs, 7/10 with 40). Dropping the held-out centres in each fold gave 10/10 for both.
        expectation=expectation,
        lscde=jaxal.LSCDEConfig(standardize=True, cv_mask_heldout_centres=mask_heldout_centres),
        reirl=jaxal.REIRLConfig(n_samples=n_samples, n_iters=n_iters), vi=jaxal.VIConfig(n_sweeps=n_sweeps),
    )
    return {
        "goal": res.goal,
        "true_goal": prob.true_goal,
        "reaches_goal": greedy_reaches(prob.learner, res.policy, prob.true_goal, 2 * size),
        "sigma": res.mapping.sigma,
        "lambda": res.mapping.lam,
        "fallbacks": res.n_fallbacks,
        # How well the mapping recovers the learner's features of the demonstrations' last states.
        "mean_map_error": jnp.mean(jnp.linalg.norm(
            res.mapping.conditional_mean(prob.demos_x[:, -1]) - prob.learner.state_features[prob.true_goal],
            axis=-1)),
    }


def run(n_seeds: int = 5, seed: int = 0, **sizes) -> dict:
    """``n_seeds`` independent seeds in ONE jitted, vmapped call; returns NumPy arrays."""
    keys = jax.random.split(jax.random.key(seed), n_seeds)
    fn = jax.jit(jax.vmap(lambda k: solve_one(k, **sizes)))
    return {k: np.asarray(v) for k, v in fn(keys).items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=10)
    parser.add_argument("--n-pairs", type=int, default=60)
    parser.add_argument("--n-iters", type=int, default=300)
    parser.add_argument("--expectation", choices=("mean", "density"), default="mean")
    parser.add_argument("--reference-cv", action="store_true",
                        help="keep held-out kernel centres in cross-validation (the reference code's behaviour)")
    args = parser.parse_args()
    t0 = time.perf_counter()
    out = run(args.seeds, args.seed, size=args.size, n_pairs=args.n_pairs, n_iters=args.n_iters,
              expectation=args.expectation, mask_heldout_centres=not args.reference_cv)
    hit = out["goal"] == out["true_goal"]
    print(f"{args.seeds} seeds in {time.perf_counter() - t0:.1f} s (compile included)")
    print(f"recovered goal == true goal: {int(hit.sum())}/{hit.size} (recovered {out['goal'].tolist()}, "
          f"true {out['true_goal'].tolist()})")
    print(f"greedy policy reaches the goal from every state: {int((out['reaches_goal'] == 1).sum())}/{hit.size}")
    print(f"LSCDE sigma {np.round(out['sigma'], 3).tolist()}, lambda {np.round(out['lambda'], 4).tolist()}")
    print(f"|m(x_H) - y(goal)| mean {float(out['mean_map_error'].mean()):.3f} (learner units; spacing {SCALE})")


if __name__ == "__main__":
    main()
