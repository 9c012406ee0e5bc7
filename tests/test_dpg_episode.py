"""COPDAC-Q's episode logic (``dpg.episode``) against a NumPy loop, and the pendulum's reward as DPG sees it.

A toy task whose state is a counter (s' = s + 1, the action ignored) ends when the counter reaches ``end``: the
episode must take exactly ``end`` steps, discount the last one by 0 (the terminal state has no value) and every
other by gamma, read the reward of the next state with its sign and scale, and leave the weights alone for the
padding steps after the end. With sigma_b = 0 the behaviour action is mu(s), so nothing is random and the NumPy
loop below is the whole computation (Silver et al. 2014, eq. 18-20).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import dpg
from jaxal.domains import mc2pendulum as mp


class Toy(NamedTuple):
    end: jax.Array  # [] the counter value at which the episode ends
    reward_scale: jax.Array  # [] r(s') = reward_scale * (s' - 0.5)


def _init(p, key):
    del key
    return jnp.zeros((), jnp.float32)


def _step(p, s, a):
    del a
    return s + 1.0


def _psi(p, s):
    return jnp.stack([jnp.ones_like(s), s / 4.0, jnp.cos(s)])


def _reward(p, s):
    return p.reward_scale * (s - 0.5)


def _terminal(p, s):
    return s >= p.end


TOY = dpg.DPGTask(_init, _step, _psi, _reward, _terminal)


def _np_psi(s):
    return np.array([1.0, s / 4.0, np.cos(s)])


def numpy_episode(w0, hyper, end, reward_scale, max_steps):
    """The episode as a plain loop: COPDAC-Q updates until the terminal state, discount 0 at it."""
    theta, w, v = (np.asarray(x, np.float64).copy() for x in w0)
    g, u_max = float(hyper.gamma), float(hyper.u_max)
    s, steps = 0.0, 0
    for _ in range(max_steps):
        psi = _np_psi(s)
        pre = theta @ psi
        mu = np.clip(pre, -u_max, u_max)
        a = mu  # sigma_b = 0
        s_next = s + 1.0
        r = reward_scale * (s_next - 0.5)
        terminal = s_next >= end
        discount = 0.0 if terminal else g
        adv = psi @ w
        delta = r + discount * (v @ _np_psi(s_next)) - ((a - mu) * adv + v @ psi)
        step = float(hyper.a_theta) * adv
        if (pre >= u_max and adv > 0) or (pre <= -u_max and adv < 0):
            step = 0.0
        theta, w, v = (theta + step * psi, w + float(hyper.a_w) * delta * (a - mu) * psi,
                       v + float(hyper.a_v) * delta * psi)
        s, steps = s_next, steps + 1
        if terminal:
            break
    return (theta, w, v), steps


@pytest.mark.parametrize("end,reward_scale", [(1, 3.0), (1, -3.0), (3, 0.5), (8, 1.0)])
def test_dpg_episode__terminal_discount_reward_sign_and_no_update_after_the_end(end, reward_scale):
    max_steps = 6
    hyper = dpg.default_hyper(sigma_b=0.0, a_theta=0.1, a_w=0.05, a_v=0.2, gamma=0.9, u_max=2.0)
    rng = np.random.default_rng(end)
    # Nonzero starting weights: with v = 0 the discount of v(s') would not show.
    w0 = dpg.DPGWeights(*(jnp.asarray(rng.normal(size=3), jnp.float32) for _ in range(3)))
    carry = dpg.DPGCarry(w0, hyper, Toy(jnp.float32(end), jnp.float32(reward_scale)))
    out, steps = jax.jit(lambda c, k: dpg.episode(TOY, dpg.DPGStatic(max_steps=max_steps), c, k))(
        carry, jax.random.key(0))
    want, want_steps = numpy_episode(w0, hyper, end, reward_scale, max_steps)
    assert int(steps) == min(want_steps, max_steps) == min(end, max_steps)
    for got, exp, name in zip(out.weights, want, ("theta", "w", "v"), strict=True):
        np.testing.assert_allclose(np.asarray(got), exp, rtol=1e-5, atol=1e-6, err_msg=name)


def test_dpg_episode__one_step_task_learns_the_reward_it_is_given():
    """From zero weights, one terminal step: v = a_v r psi(s_0); the reward's sign and scale reach v as given."""
    hyper = dpg.default_hyper(sigma_b=0.0, a_v=0.5)
    for r in (2.0, -2.0):
        carry = dpg.init_carry(3, hyper, Toy(jnp.float32(1.0), jnp.float32(r)))
        out, steps = dpg.episode(TOY, dpg.DPGStatic(max_steps=4), carry, jax.random.key(1))
        assert int(steps) == 1
        np.testing.assert_allclose(np.asarray(out.weights.v), 0.5 * r * 0.5 * _np_psi(0.0), rtol=1e-6)


def test_dpg_episode__pendulum_reward_is_the_estimated_reward_with_its_sign():
    """What COPDAC-Q reads on the pendulum: R_hat(s') = theta^T psi(y(s')) + offset, psi the RBF lattice, and the
    normalised reward a positive multiple of R_hat (maxabs) or its affine map onto [-1, 0] (shifted)."""
    params = mp.build_params()
    centres = np.asarray(params.reward_centres, np.float64)
    widths = np.asarray(params.reward_widths, np.float64)
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(2, centres.shape[0]))
    lattice_r = theta @ np.exp(-0.5 * (((centres[:, None, :] - centres[None]) / widths) ** 2).sum(-1)).T
    for mode in mp.REWARD_NORMS:
        th, off = (np.asarray(a, np.float64) for a in mp.normalise_reward(params, jnp.asarray(theta, jnp.float32),
                                                                            mode))
        hi, lo = lattice_r.max(axis=1), lattice_r.min(axis=1)
        if mode == "maxabs":
            scale, shift = np.abs(lattice_r).max(axis=1), np.zeros(2)
        else:
            scale, shift = hi - lo, -hi / (hi - lo)
        np.testing.assert_allclose(th, theta / scale[:, None], rtol=1e-4, err_msg=mode)
        np.testing.assert_allclose(off, shift, rtol=1e-4, atol=1e-6, err_msg=mode)
        # At pendulum states: the task's reward, against the RBF features computed here.
        for angle, speed in ((np.pi, 0.0), (0.3, -1.2), (2.0, 4.0)):
            state = mp.PendulumState(jnp.float32(angle), jnp.float32(speed))
            phi = (angle - np.pi + np.pi) % (2 * np.pi) - np.pi
            psi = np.exp(-0.5 * ((((np.array([phi, speed]) - centres) / widths) ** 2).sum(-1)))
            tp = mp.PendulumTaskParams(params, jnp.asarray(th[0], jnp.float32), jnp.float32(off[0]))
            got = float(mp.PENDULUM_TASK.reward(tp, state))
            assert got == pytest.approx(psi @ th[0] + off[0], rel=1e-4, abs=1e-5), (mode, angle, speed)
