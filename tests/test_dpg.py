"""COPDAC-Q (Silver et al. 2014): the update rule, a linear-quadratic problem of known gain, the pendulum."""

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import dpg
from jaxal.domains import mc2pendulum as mp

# ----------------------------------------------------------------------------------------------------------
# A 1-D linear system s' = s + a dt with reward -(s'^2 + c a^2) and features psi(s) = s: the best policy is
# linear, a = -k s, with k from the discounted Riccati equation.

DT = 0.1
COST_A = 1.0
GAMMA_LQ = 0.9


class LQState(NamedTuple):
    s: jax.Array  # []
    a: jax.Array  # [] last action, so that the reward can be a function of the next state


def _lq_init(p, key):
    del p, key
    return LQState(jnp.float32(1.0), jnp.float32(0.0))


def _lq_step(p, state, a):
    del p
    return LQState(state.s + a * DT, a)


def _lq_psi(p, state):
    del p
    return state.s[None]


def _lq_reward(p, state):
    del p
    return -(state.s**2 + COST_A * state.a**2)


def _lq_terminal(p, state):
    del p
    return state.s > 1e6  # never, in practice


LQ_TASK = dpg.DPGTask(_lq_init, _lq_step, _lq_psi, _lq_reward, _lq_terminal)


def riccati_gain(gamma=GAMMA_LQ, dt=DT, c=COST_A, sweeps=2000):
    """Optimal gain k of a = -k s for max sum_t gamma^t -(s_{t+1}^2 + c a_t^2), V(s) = -P s^2."""
    p = 0.0
    for _ in range(sweeps):
        q = 1.0 + gamma * p  # cost of s' = s + a dt, now and onwards
        k = q * dt / (q * dt**2 + c)
        p = q * (1.0 - k * dt) ** 2 + c * k**2
    return k


def test_riccati_gain__matches_brute_force_over_linear_gains():
    ks = np.linspace(0.0, 5.0, 50001)
    rho = 1.0 - ks * DT
    cost = (rho**2 + COST_A * ks**2) / (1.0 - GAMMA_LQ * rho**2)
    assert riccati_gain() == pytest.approx(ks[np.argmin(cost)], abs=1e-3)


def test_copdac_q__converges_to_the_riccati_gain():
    n_seeds, n_chunks = 8, 3
    hyper = dpg.default_hyper(sigma_b=0.2, a_theta=0.003, a_w=0.03, a_v=0.03, gamma=GAMMA_LQ, u_max=10.0)
    static = dpg.DPGStatic(max_steps=50)
    chunk = jax.jit(jax.vmap(lambda c, k: dpg.train_chunk(LQ_TASK, static, c, k, 2000)))
    carry = jax.vmap(lambda _: dpg.init_carry(1, hyper, None))(jnp.arange(n_seeds))
    keys = jax.random.split(jax.random.key(1), n_chunks * n_seeds).reshape(n_chunks, n_seeds)
    for i in range(n_chunks):
        carry, steps = chunk(carry, keys[i])
    gain = -np.asarray(carry.weights.theta[:, 0])
    k_star = riccati_gain()
    assert k_star == pytest.approx(0.607, abs=1e-3)
    assert np.mean(gain) == pytest.approx(k_star, abs=0.04)
    assert np.all(np.abs(gain - k_star) < 0.12)
    np.testing.assert_array_equal(steps, 50)


# ----------------------------------------------------------------------------------------------------------
# The update rule


def test_copdac_q_update__matches_the_equations():
    rng = np.random.default_rng(0)
    psi_s, psi_n, theta, w, v = (rng.normal(size=4).astype(np.float32) for _ in range(5))
    theta = theta * 0.1  # keep mu inside the bound
    hyper = dpg.default_hyper(a_theta=0.1, a_w=0.2, a_v=0.3, gamma=0.9, u_max=2.0)
    a, r = 0.7, -0.4
    new = dpg.copdac_q_update(
        dpg.DPGWeights(*map(jnp.asarray, (theta, w, v))), hyper, psi_s, a, r, 0.9, psi_n
    )
    mu = theta @ psi_s
    delta = r + 0.9 * v @ psi_n - ((a - mu) * psi_s @ w + v @ psi_s)
    np.testing.assert_allclose(new.theta, theta + 0.1 * psi_s * (psi_s @ w), rtol=1e-5)
    np.testing.assert_allclose(new.w, w + 0.2 * delta * psi_s * (a - mu), rtol=1e-5)
    np.testing.assert_allclose(new.v, v + 0.3 * delta * psi_s, rtol=1e-5)


@pytest.mark.parametrize("project", [True, False])
def test_copdac_q_update__projection_drops_outward_actor_steps(project):
    hyper = dpg.default_hyper(u_max=2.0)
    psi = jnp.array([1.0, 0.5])
    zeros = jnp.zeros(2)

    def update(th, w):
        weights = dpg.DPGWeights(th, w, zeros)
        return dpg.copdac_q_update(weights, hyper, psi, 0.0, 0.0, 0.98, psi, project).theta

    past_top, past_bottom = jnp.array([3.0, 0.0]), jnp.array([-3.0, 0.0])
    up, down = jnp.array([1.0, 0.0]), jnp.array([-1.0, 0.0])
    # Pushing further out: dropped when projecting; pulling back in: always taken.
    assert bool(jnp.all(update(past_top, up) == past_top)) == project
    assert bool(jnp.all(update(past_bottom, down) == past_bottom)) == project
    assert float(update(past_top, down) @ psi) < 3.0
    assert float(update(past_bottom, up) @ psi) > -3.0


def test_train_chunk__hyperparameters_do_not_retrace():
    static = dpg.DPGStatic(max_steps=20)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(carry, key):
        return dpg.train_chunk(LQ_TASK, static, carry, key, 5)

    chex.clear_trace_counter()
    for i, (sigma_b, a_theta, gamma, u_max) in enumerate([(0.1, 0.01, 0.9, 1.0), (0.5, 0.02, 0.8, 3.0)]):
        hyper = dpg.default_hyper(
            sigma_b=sigma_b, a_theta=a_theta, a_w=0.01 * (i + 1), gamma=gamma, u_max=u_max
        )
        carry, steps = run(dpg.init_carry(1, hyper, None), jax.random.key(i))
        carry, steps = run(carry, jax.random.key(10 + i))
    assert steps.shape == (5,)


def test_greedy_episode_length__counts_steps_to_terminal():
    # theta = 0 on the LQ task: mu = 0, the state never moves and no terminal state is reached.
    static = dpg.DPGStatic(max_steps=30)
    carry = dpg.init_carry(1, dpg.default_hyper(), None)
    result = jax.jit(dpg.greedy_episode_length, static_argnums=(0, 1))(
        LQ_TASK, static, carry, jax.random.key(0)
    )
    assert int(result.steps) == 30 and not bool(result.reached)
    # Full torque from hanging at rest never swings the pendulum up (2 < m g l), so max_steps is returned.
    tp = mp.PendulumTaskParams(mp.build_params(), jnp.zeros(121))
    k = mp.n_dpg_features(tp.domain)
    theta = jnp.zeros(k).at[-1].set(5.0)  # the bias feature: mu = +u_max everywhere
    carry = dpg.init_carry(k, dpg.default_hyper(), tp)._replace(weights=dpg.DPGWeights(theta, theta, theta))
    result = dpg.greedy_episode_length(
        mp.PENDULUM_HANDMADE_TASK, dpg.DPGStatic(100), carry, jax.random.key(0)
    )
    assert int(result.steps) == 100 and not bool(result.reached)


# ----------------------------------------------------------------------------------------------------------
# The control test of docs/design.md 3.6: the hand-made reward (cos th - 1) / 2 with the default hyperparameters.

N_TRIALS = 3
N_EPISODES = 1000
BANG_BANG_FLOOR = 57


def test_copdac_q__swings_the_pendulum_up_with_a_handmade_reward():
    static = dpg.DPGStatic(max_steps=mp.MAX_STEPS, project_actor=True)
    task_params = mp.PendulumTaskParams(mp.build_params(), jnp.zeros(121))
    n_features = mp.n_dpg_features(task_params.domain)
    carry = jax.vmap(lambda _: dpg.init_carry(n_features, dpg.default_hyper(), task_params))(
        jnp.arange(N_TRIALS)
    )
    keys = jax.random.split(jax.random.key(0), N_TRIALS)
    k_train, k_greedy = jax.vmap(jax.random.split, out_axes=1)(keys)
    chunk = jax.jit(
        jax.vmap(lambda c, k: dpg.train_chunk(mp.PENDULUM_HANDMADE_TASK, static, c, k, N_EPISODES // 2)),
    )
    carry, steps_a = chunk(carry, jax.vmap(lambda k: jax.random.fold_in(k, 0))(k_train))
    carry, steps_b = chunk(carry, jax.vmap(lambda k: jax.random.fold_in(k, 1))(k_train))
    greedy = jax.jit(
        jax.vmap(lambda c, k: dpg.greedy_episode_length(mp.PENDULUM_HANDMADE_TASK, static, c, k))
    )
    result = greedy(carry, k_greedy)
    assert bool(jnp.all(result.reached)), result
    assert bool(jnp.all((result.steps >= BANG_BANG_FLOOR) & (result.steps <= 80))), result.steps
    # Learning: the behaviour policy's episodes shorten from the 500-step limit.
    assert bool(jnp.all(steps_a[:, :50].mean(1) > 450))
    assert bool(jnp.all(steps_b[:, -100:].mean(1) < 150))
