"""Evaluation metrics (paper sec. IV-A-2, docs/design.md 3.5): policy loss, terminal state, learning curves; the
success probability of a policy in a stochastic MDP."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxal.core import mdp

# R_hat values within this relative distance of the maximum count as tied maxima (float32 rewards).
ARGMAX_RTOL = 1e-6


def argmax_ties(reward: jax.Array, rtol: float = ARGMAX_RTOL) -> jax.Array:
    """Mask [S] of the states tied for the maximum of R_hat (all states for a constant reward)."""
    best = jnp.max(reward)
    scale = jnp.maximum(jnp.max(jnp.abs(reward)), 1e-30)
    return reward >= best - rtol * scale


def reward_flags(ties: jax.Array, reward_half: jax.Array) -> dict:
    """The learned reward's two reserved flags, from its ties (``argmax_ties``) and the reward of theta_half:
    ``constant_reward`` (every state tied for the maximum) and ``argmax_stable`` (theta_half's reward has the
    same maximisers, so the stopping iteration did not decide them)."""
    return {"constant_reward": jnp.all(ties), "argmax_stable": jnp.all(ties == argmax_ties(reward_half))}


def policy_loss_table(vbar: jax.Array, goals: jax.Array) -> jax.Array:
    """L(g, g') = mean_s |Vbar_g(s) - Vbar_g'(s)| for each true goal g in ``goals`` and every g' -> [G, S]."""
    return jax.vmap(lambda g: jnp.mean(jnp.abs(vbar[g][None, :] - vbar), axis=1))(goals)


def policy_loss(loss_row: jax.Array, reward: jax.Array) -> jax.Array:
    """The paper's policy loss (sec. IV-A-2; Ramachandran & Amir's variant) of R_hat for one true goal.

    g_hat = argmax_s R_hat(s); L = mean_s |Vbar_g(s) - Vbar_g_hat(s)|. Ties for the maximum (a constant
    reward included) give the mean of L over the tied states: the expected loss of a uniform tie-break.

    Args:
      loss_row: [S] L(g, g') for the true goal g and every candidate g' (``policy_loss_table``).
      reward: [S] R_hat.
    """
    ties = argmax_ties(reward)
    return jnp.sum(jnp.where(ties, loss_row, 0.0)) / jnp.sum(ties)


def tied_mean(values: jax.Array, reward: jax.Array) -> jax.Array:
    """Mean of ``values`` [S, ...] over the states tied for max R_hat (e.g. g_hat's coordinates)."""
    ties = argmax_ties(reward).astype(values.dtype)
    return jnp.tensordot(ties, values, axes=1) / jnp.sum(ties)


def policy_loss_classic(
    next_state: jax.Array, true_reward: jax.Array, v_star: jax.Array, policy: jax.Array, gamma: jax.Array
) -> jax.Array:
    """Classical policy loss mean_s |V*(s) - V^pi_hat(s)| / max_s V*(s) under the TRUE reward (docs/design.md 3.5)."""
    v_pi = mdp.evaluate_policy(next_state, policy, true_reward, gamma)
    return jnp.mean(jnp.abs(v_star - v_pi)) / jnp.max(v_star)


def policy_loss_classic_stochastic(
    next_state: jax.Array, prob: jax.Array, true_reward: jax.Array, v_star: jax.Array, policy: jax.Array,
    gamma: jax.Array
) -> jax.Array:
    """``policy_loss_classic`` in a stochastic MDP (successor lists next_state, prob [S, A, B]): V^pi evaluated
    exactly under the transition probabilities (``mdp.evaluate_policy_stochastic``)."""
    v_pi = mdp.evaluate_policy_stochastic(next_state, prob, policy, true_reward, gamma)
    return jnp.mean(jnp.abs(v_star - v_pi)) / jnp.max(v_star)


def success_probability(next_state: jax.Array, prob: jax.Array, policy: jax.Array, start: jax.Array,
                        goal: jax.Array, n_steps: int) -> jax.Array:
    """P(the goal state is reached within ``n_steps`` steps) following a deterministic policy from the start
    distribution ``start`` [S] in a stochastic MDP (successor lists [S, A, B]), computed exactly.

    The state distribution is pushed through P_pi with the goal made absorbing: the probability mass that reaches
    the goal is taken out and counted, so what the policy does after the goal does not matter (an episode that
    succeeds there, as a rollout that stops at the first visit).
    """
    succ, p = mdp.policy_branches(next_state, prob, policy)
    at_goal = jax.nn.one_hot(goal, start.shape[0], dtype=start.dtype)

    def step(carry, _):
        d, hit = carry
        hit = hit + jnp.sum(d * at_goal)
        d = d * (1 - at_goal)
        return (jnp.zeros_like(d).at[succ].add(d[:, None] * p.astype(d.dtype)), hit), None

    (d, hit), _ = jax.lax.scan(step, (start, jnp.zeros((), start.dtype)), None, length=n_steps)
    return hit + jnp.sum(d * at_goal)


def moving_average(x: jax.Array, window: int) -> jax.Array:
    """Trailing moving average over the last axis; the first window-1 entries average what exists so far."""
    c = jnp.cumsum(x, axis=-1)
    shifted = jnp.concatenate([jnp.zeros_like(c[..., :window]), c[..., :-window]], axis=-1)
    counts = jnp.minimum(jnp.arange(1, x.shape[-1] + 1), window)
    return (c - shifted[..., : x.shape[-1]]) / counts
