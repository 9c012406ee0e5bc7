"""The pendulum swing-up as a DPG task (``jaxal.core.dpg.DPGTask``): start, step, features, reward, terminal.

The reward is the estimated one, R_hat(s') = theta^T psi(y(s')) (normalised by the caller, docs/design.md 3.6), or
the control test's hand-made reward; the DPG features are the normalised RBF lattice plus a bias.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.core import dpg
from jaxal.domains.mc2pendulum.dynamics import (
    PendulumState,
    pendulum_features,
    pendulum_init_state,
    pendulum_step,
    pendulum_upright,
)
from jaxal.domains.mc2pendulum.lattices import MC2PendulumParams, agent_psi, dpg_features


class PendulumTaskParams(NamedTuple):
    """What the DPG task functions read: the domain, the reward weights and the start angle."""

    domain: MC2PendulumParams
    reward_theta: jax.Array  # [121] weights of the reward features (normalised by the caller, docs/design.md 3.6)
    reward_offset: jax.Array | float = 0.0  # [] added to the reward (the shifted normalisation of docs/design.md 3.6)
    start_phi: jax.Array | float = 0.0  # [] start angle from hanging, at rest (0: the task's start)


def _task_init(tp: PendulumTaskParams, key: jax.Array) -> PendulumState:
    del key
    s0 = pendulum_init_state()
    return s0._replace(theta=s0.theta + jnp.asarray(tp.start_phi, s0.theta.dtype))


def eval_start_angles(n: int) -> np.ndarray:
    """n start angles phi from hanging [n], equally spaced strictly between the two sides of upright.

    phi_j = -pi + 2 pi (j + 1) / (n + 1): the circle cut into n + 1 equal arcs at upright; with n = 16 the
    spacing is 0.37 rad, so no start lies in the default 0.25 rad upright window.
    """
    return (-np.pi + 2.0 * np.pi * np.arange(1, n + 1) / (n + 1)).astype(np.float32)


def _task_step(tp: PendulumTaskParams, state: PendulumState, action: jax.Array) -> PendulumState:
    return pendulum_step(tp.domain.pendulum, state, action)


def _task_psi(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return dpg_features(tp.domain, pendulum_features(state))


def _task_terminal(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return pendulum_upright(tp.domain.pendulum, state)


def estimated_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """R_hat(s') = theta^T psi(y(s')) + offset, the REIRL reward on the next state's features."""
    return agent_psi(tp.domain, pendulum_features(state)) @ tp.reward_theta + tp.reward_offset


def handmade_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """The control test's reward (cos th - 1) / 2 in [-1, 0], th from upright (docs/design.md 3.6)."""
    del tp
    return 0.5 * (jnp.cos(state.theta) - 1.0)


# Module-level tasks: a DPGTask of the same functions compares equal, so jit caches across calls.
PENDULUM_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, estimated_reward, _task_terminal)
PENDULUM_HANDMADE_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, handmade_reward, _task_terminal)
