"""Mountain car -> pendulum (sec. IV-C): dynamics against gymnasium, corresponding points, demonstrations."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.domains import mc2pendulum as mp

PARAMS = mp.build_params()
N_STATES = 200


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(20240601)


def test_mountain_car_step__matches_gymnasium(rng):
    env = gym.make("MountainCarContinuous-v0").unwrapped
    env.reset(seed=0)
    p = rng.uniform(-1.2, 0.6, N_STATES).astype(np.float32)
    v = rng.uniform(-0.07, 0.07, N_STATES).astype(np.float32)
    a = rng.uniform(-1.5, 1.5, N_STATES).astype(np.float32)  # beyond the bound, to exercise the action clip
    # Near the left wall moving left, to exercise the wall's velocity reset; and the bounds themselves.
    p[:20], v[:20] = rng.uniform(-1.2, -1.15, 20), rng.uniform(-0.07, -0.02, 20)
    p[20:25], v[20:25] = -1.2, 0.0
    p[25:30], v[25:30] = 0.6, 0.07
    expected = []
    for i in range(N_STATES):
        env.state = np.array([p[i], v[i]], dtype=np.float32)
        env.step(np.array([a[i]], dtype=np.float32))
        expected.append(np.array(env.state, dtype=np.float64))
    expected = np.stack(expected)
    got = jax.jit(jax.vmap(mp.mountain_car_step, in_axes=(None, 0, 0)))(
        PARAMS.car, mp.MountainCarState(jnp.asarray(p), jnp.asarray(v)), jnp.asarray(a)
    )
    np.testing.assert_allclose(got.position, expected[:, 0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got.velocity, expected[:, 1], rtol=1e-5, atol=1e-7)
    assert np.any(expected[:20, 1] == 0.0), "the wall reset was not exercised"
    np.testing.assert_array_equal(np.asarray(got.velocity)[expected[:, 1] == 0.0], 0.0)


def test_pendulum_step__matches_gymnasium(rng):
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    th = rng.uniform(-3 * np.pi, 3 * np.pi, N_STATES).astype(np.float32)
    thdot = rng.uniform(-8.0, 8.0, N_STATES).astype(np.float32)
    u = rng.uniform(-3.0, 3.0, N_STATES).astype(np.float32)  # beyond the bound, to exercise the torque clip
    thdot[:10] = 8.0  # at the speed clip
    expected = []
    for i in range(N_STATES):
        env.state = np.array([th[i], thdot[i]], dtype=np.float64)
        env.step(np.array([u[i]], dtype=np.float32))
        expected.append(np.array(env.state, dtype=np.float64))
    expected = np.stack(expected)
    got = jax.jit(jax.vmap(mp.pendulum_step, in_axes=(None, 0, 0)))(
        PARAMS.pendulum, mp.PendulumState(jnp.asarray(th), jnp.asarray(thdot)), jnp.asarray(u)
    )
    np.testing.assert_allclose(got.theta, expected[:, 0], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(got.theta_dot, expected[:, 1], rtol=1e-6, atol=1e-5)


def test_pendulum_features__measured_from_hanging_with_the_cut_at_upright():
    state = mp.PendulumState(jnp.array([np.pi, np.pi + 0.3, np.pi - 0.3, 0.1, -0.1, 5 * np.pi]), jnp.ones(6))
    y = mp.pendulum_features(state)
    np.testing.assert_allclose(y[:, 0], [0.0, 0.3, -0.3, 0.1 - np.pi, np.pi - 0.1, 0.0], atol=1e-5)
    np.testing.assert_allclose(y[:, 1], 1.0)
    assert bool(mp.pendulum_upright(PARAMS.pendulum, mp.PendulumState(jnp.float32(0.24), jnp.float32(0.0))))
    assert bool(mp.pendulum_upright(PARAMS.pendulum, mp.PendulumState(jnp.float32(2 * np.pi - 0.2), 0.0)))
    assert not bool(
        mp.pendulum_upright(PARAMS.pendulum, mp.PendulumState(jnp.float32(0.26), jnp.float32(0.0)))
    )


def test_interpolate_trajectory__matches_numpy_interp(rng):
    n, k = 60, 100
    for last in (1, 7, 33, n - 1):
        traj = rng.normal(size=(n, 2)).astype(np.float32)
        got = jax.jit(mp.interpolate_trajectory, static_argnums=2)(jnp.asarray(traj), jnp.int32(last), k)
        times = np.arange(last + 1) / last
        tau = np.linspace(0.0, 1.0, k)
        expected = np.stack([np.interp(tau, times, traj[: last + 1, d]) for d in range(2)], axis=-1)
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


def test_expert__reaches_goal_from_whole_start_range():
    p0 = jnp.linspace(PARAMS.car.start_low, PARAMS.car.start_high, 201)
    traj = jax.jit(jax.vmap(lambda p: mp.expert_rollout(PARAMS.car, p)))(p0)
    assert bool(jnp.all(traj.reached))
    assert int(jnp.max(traj.last)) < mp.DEMO_HORIZON
    final = jnp.take_along_axis(traj.features, traj.last[:, None, None], axis=1)[:, 0]
    assert bool(jnp.all(final[:, 0] >= PARAMS.car.goal_position))
    assert bool(jnp.all(final[:, 1] >= 0.0))  # gymnasium's own termination also holds


def test_expert_demos__start_distribution_and_goal_padding():
    x = jax.jit(mp.expert_demos)(PARAMS, jax.random.key(0), jnp.int32(0))
    assert x.shape == (mp.N_DEMOS, mp.DEMO_HORIZON, 2)
    assert bool(jnp.all((x[:, 0, 0] >= -0.6) & (x[:, 0, 0] <= -0.4) & (x[:, 0, 1] == 0.0)))
    at_goal = x[..., 0] >= PARAMS.car.goal_position
    first = jnp.argmax(at_goal, axis=1)
    # Padded with the goal state: everything after the first goal state equals it.
    goal_state = x[jnp.arange(mp.N_DEMOS), first]
    after = jnp.arange(mp.DEMO_HORIZON)[None, :] >= first[:, None]
    assert bool(jnp.all(jnp.where(after[..., None], x == goal_state[:, None], True)))
    assert bool(jnp.all(at_goal[:, -1]))


def test_exploration_trajectory__reaches_upright_deterministically():
    explore = jax.jit(mp.exploration_trajectory)
    traj = explore(PARAMS, jax.random.key(3))
    again = explore(PARAMS, jax.random.key(3))
    np.testing.assert_array_equal(traj.features, again.features)
    assert bool(traj.reached)
    last = int(traj.last)
    y = np.asarray(traj.features)
    np.testing.assert_array_equal(y[0], [0.0, 0.0])  # hanging at rest
    assert abs(abs(y[last, 0]) - np.pi) <= PARAMS.pendulum.upright_tol + 1e-6  # upright
    assert np.all(np.abs(y[:last, 0]) < np.pi - PARAMS.pendulum.upright_tol)  # not before
    assert np.max(np.abs(np.diff(y[: last + 1, 0]))) <= 0.4 + 1e-5  # never crosses the +-pi cut
    np.testing.assert_array_equal(y[last:], np.broadcast_to(y[last], y[last:].shape))
    shortest = jax.jit(mp.exploration_trajectory, static_argnames="select")(
        PARAMS, jax.random.key(3), select="shortest"
    )
    assert bool(shortest.reached) and int(shortest.last) <= last


def test_paired_samples__corresponding_points_in_random_order():
    x, y = jax.jit(mp.paired_samples, static_argnums=2)(PARAMS, jax.random.key(5), mp.N_PAIRS)
    assert x.shape == (mp.N_PAIRS, 2) and y.shape == (mp.N_PAIRS, 2)
    # The start of both trajectories and their goals are among the pairs, matched with each other.
    i_start = int(jnp.argmin(jnp.abs(y[:, 0]) + jnp.abs(y[:, 1])))
    np.testing.assert_allclose(y[i_start], [0.0, 0.0], atol=1e-6)
    assert -0.6 <= float(x[i_start, 0]) <= -0.4 and float(x[i_start, 1]) == 0.0
    i_goal = int(jnp.argmax(x[:, 0]))
    assert float(x[i_goal, 0]) >= PARAMS.car.goal_position
    assert abs(abs(float(y[i_goal, 0])) - np.pi) <= PARAMS.pendulum.upright_tol + 1e-6
    # Random order: the rows are the time-ordered corresponding points, each pair kept together, permuted by a
    # permutation that is not the identity (a time-ordered set also fails a check on |phi|: it is not monotone).
    expert, agent = jax.jit(mp.pair_trajectories)(PARAMS, jax.random.key(5))
    x_t, y_t = (np.asarray(a) for a in mp.corresponding_points(expert, agent, mp.N_PAIRS))
    xy_t = np.concatenate([x_t, y_t], axis=1)
    xy = np.concatenate([np.asarray(x), np.asarray(y)], axis=1)
    index = np.argmin(np.abs(xy[:, None, :] - xy_t[None, :, :]).max(axis=-1), axis=1)
    np.testing.assert_allclose(xy, xy_t[index], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.sort(index), np.arange(mp.N_PAIRS))
    assert np.mean(index == np.arange(mp.N_PAIRS)) < 0.1 and abs(np.corrcoef(index, np.arange(mp.N_PAIRS))[0, 1]) < 0.5


def test_reirl_samples__uniform_torques_from_hanging():
    obs = jax.jit(mp.reirl_samples)(PARAMS, jax.random.key(7))
    assert obs.shape == (mp.N_REIRL, mp.REIRL_HORIZON, 2)
    np.testing.assert_array_equal(obs[:, 0], 0.0)
    assert bool(jnp.all(jnp.isfinite(obs)))
    assert bool(jnp.all(jnp.abs(obs[..., 1]) <= 8.0))
    # A torque of at most 2 changes the speed of a pendulum at rest by at most 3 * 2 * dt.
    assert bool(jnp.all(jnp.abs(obs[:, 1, 1]) <= 0.3 + 1e-6)) and float(jnp.max(jnp.abs(obs[:, 1, 1]))) > 0.2
    psi = mp.agent_psi(PARAMS, obs)
    assert psi.shape == (mp.N_REIRL, mp.REIRL_HORIZON, 121)
    counts = mp.trajectory_features(PARAMS, obs[:3], jnp.float32(0.98))
    np.testing.assert_allclose(counts, np.einsum("t,mtk->mk", 0.98 ** np.arange(200), psi[:3]), rtol=1e-4)


def test_rbf_features__lattice_and_widths():
    centres, widths = PARAMS.reward_centres, PARAMS.reward_widths
    assert centres.shape == (121, 2)
    np.testing.assert_allclose(widths, [2 * np.pi / 10, 1.6], rtol=1e-6)
    np.testing.assert_allclose(centres.min(0), [-np.pi, -8.0], rtol=1e-6)
    np.testing.assert_allclose(centres.max(0), [np.pi, 8.0], rtol=1e-6)
    psi = mp.rbf_features(centres[5] + jnp.array([widths[0], 0.0]), centres, widths)
    assert float(psi[5]) == pytest.approx(np.exp(-0.5), rel=1e-5)
    assert float(psi[5 + 11]) == pytest.approx(1.0, rel=1e-5)  # phi is the major index
    assert mp.rbf_features(jnp.zeros((3, 4, 2)), centres, widths).shape == (3, 4, 121)
    psi_dpg = mp.dpg_features(PARAMS, jnp.array([[0.3, -2.0], [3.0, 7.5]]))
    assert psi_dpg.shape == (2, mp.n_dpg_features(PARAMS))
    np.testing.assert_allclose(psi_dpg[:, :-1].sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(psi_dpg[:, -1], 1.0)


def test_pump_exploration__noise_free_rollout_matches_gymnasium():
    """pump with no noise is the bang-bang u = 2 sign(phi_dot), sign(0) = +1: the same rollout as gymnasium's."""
    params = mp.build_params(pump_sd=0.0)
    traj = jax.jit(mp.exploration_trajectory, static_argnums=(2, 3))(params, jax.random.key(0), 4, 200)
    assert bool(traj.reached)
    last = int(traj.last)
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    env.state = np.array([np.pi, 0.0])
    phi, phi_dot = [0.0], [0.0]
    for _ in range(last):
        u = 2.0 if env.state[1] >= 0 else -2.0
        env.step(np.array([u], dtype=np.float32))
        phi.append((env.state[0] % (2 * np.pi)) - np.pi)
        phi_dot.append(env.state[1])
    y = np.asarray(traj.features[: last + 1])
    np.testing.assert_allclose(y[:, 1], phi_dot, atol=2e-4)
    np.testing.assert_allclose(y[:, 0], phi, atol=2e-4)
    assert abs(abs(phi[-1]) - np.pi) <= 0.25 and np.all(np.abs(np.abs(phi[:-1]) - np.pi) > 0.25)


def test_pump_exploration__reaches_upright_fast_and_draws_float32():
    trajs = jax.jit(jax.vmap(lambda k: mp.exploration_trajectory(PARAMS, k)))(jax.random.split(jax.random.key(2), 64))
    gauss = jax.jit(jax.vmap(lambda k: mp.exploration_trajectory(PARAMS, k, policy="gaussian")))(
        jax.random.split(jax.random.key(2), 64))
    assert bool(jnp.all(trajs.reached)) and bool(jnp.all(gauss.reached))
    # Pumping adds energy every step; the Gaussian policy's random walk takes several times longer.
    assert int(jnp.max(trajs.last)) < 100 and int(jnp.min(gauss.last)) > 2 * int(jnp.max(trajs.last))
    key = jax.random.key(11)

    def noise():
        return mp.exploration_torques(mp.build_params(), key, 30, "pump")[0]

    n32 = np.asarray(noise())
    with jax.enable_x64(True):
        n64 = np.asarray(noise())
    assert n64.dtype == np.float64
    np.testing.assert_array_equal(n32, n64.astype(np.float32))
