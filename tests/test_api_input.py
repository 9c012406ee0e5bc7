"""Bad input to the public API: one ValueError naming the argument, the shape and dtype it needs and what it got,
before any kernel runs, also under jax.jit and jax.vmap (shapes are static there)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxal
from jaxal.errors import ConfigError

pytest.importorskip("gymnasium")

AGENT = jaxal.grid_mdp((3, 3))  # S = 9, A = 9, y = (row, col) + 1
N, DX, DY = 12, 3, 2
X = jnp.ones((N, DX))
Y = jnp.ones((N, DY))
DEMOS = jnp.ones((4, 5, DX))  # M = 4 demonstrations of H = 5 steps
FEATS = jaxal.onehot_features(AGENT.state_features)
KEY = jax.random.key(0)
SMALL = dict(lscde=jaxal.LSCDEConfig(n_kernels=5, n_folds=2), reirl=jaxal.REIRLConfig(n_samples=20, n_iters=5),
             vi=jaxal.VIConfig(n_sweeps=5))


def one_line(err: pytest.ExceptionInfo, *parts: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg.split("\n--------------------")[0].strip()  # JAX appends its traceback note
    for part in parts:
        assert part in msg, (part, msg)


def raises(*parts):
    class _Check:
        def __enter__(self):
            self.ctx = pytest.raises(ValueError)
            self.info = self.ctx.__enter__()
            return self.info

        def __exit__(self, *exc):
            out = self.ctx.__exit__(*exc)
            one_line(self.info, *parts)
            return out

    return _Check()


# ---------------------------------------------------------------------------------------------------------
# apprenticeship: demonstrations of the wrong dimension, and flattened ones, first


def test_apprenticeship__demos_of_the_wrong_feature_dimension():
    with raises("demos_x: expected a float array [M, H, dx] with dx = 3 (from x_pairs)", "got shape (4, 5, 2)"):
        jaxal.apprenticeship(KEY, (X, Y), jnp.ones((4, 5, 2)), AGENT, FEATS, **SMALL)


def test_apprenticeship__flattened_demos():
    with raises("demos_x: expected a float array [M, H, dx]", "got shape (20, 3)", "one [H, dx] walk"):
        jaxal.apprenticeship(KEY, (X, Y), DEMOS.reshape(-1, DX), AGENT, FEATS, **SMALL)


@pytest.mark.parametrize("args, parts", [
    (dict(pairs=X), ["pairs: expected a tuple (x_pairs [n, dx], y_pairs [n, dy])", "got ArrayImpl"]),
    (dict(pairs=(X, Y[:5])), ["y_pairs: expected a float array [n, dy] with n = 12 (from x_pairs)", "(5, 2)"]),
    (dict(pairs=(X, jnp.ones((N, 3)))), ["agent_mdp.state_features: expected a float array [S, dy] with "
                                         "dy = 3 (from y_pairs)", "got shape (9, 2)"]),
    (dict(pairs=(X.astype(jnp.complex64), Y)), ["x_pairs: expected a float array [n, dx]", "complex64"]),
    (dict(agent_mdp=AGENT._replace(next_state=AGENT.next_state.astype(jnp.float32))),
     ["agent_mdp.next_state: expected an integer array [S, A, B]", "float32"]),
    (dict(agent_mdp=AGENT._replace(initial=jnp.ones(4) / 4)),
     ["agent_mdp.initial: expected a float array [S] with S = 9 (from agent_mdp.next_state)", "got shape (4,)"]),
    (dict(agent_mdp="grid"), ["agent_mdp: expected a jaxal.TabularMDP", "got str"]),
    (dict(features=jaxal.onehot_features(jnp.ones((9, 3)))),
     ["features.centres: expected a float array [K, dy] with dy = 2 (from agent_mdp.state_features)"]),
    (dict(features="onehot"), ["features: expected reward features", "got str"]),
    (dict(key=0), ["key: expected one PRNG key", "got shape () int"]),
    (dict(key=jax.random.split(KEY, 3)), ["key: expected one PRNG key", "vmap over keys instead"]),
    (dict(reirl=jaxal.REIRLConfig(gamma=jnp.ones(2))), ["reirl.gamma: expected a float array []", "got shape (2,)"]),
    (dict(reirl=jaxal.REIRLConfig(gamma=1.0)), ["invalid config: reirl.gamma=1.0: a discount rate in [0, 1)"]),
    (dict(lscde="small"), ["lscde: expected a jaxal.LSCDEConfig (the lscde.* settings)", "got str"]),
])
def test_apprenticeship__each_bad_argument(args, parts):
    kw = dict(key=KEY, pairs=(X, Y), demos_x=DEMOS, agent_mdp=AGENT, features=FEATS)
    kw.update(args)
    with raises(*parts):
        jaxal.apprenticeship(kw.pop("key"), kw.pop("pairs"), kw.pop("demos_x"), kw.pop("agent_mdp"),
                             kw.pop("features"), **{**SMALL, **kw})


def test_apprenticeship__gymnasium_model_needs_features():
    import gymnasium as gym

    model = jaxal.from_gymnasium(gym.make("FrozenLake-v1", map_name="4x4"))
    with raises("agent_mdp: has no agent features", "jaxal.tabular_mdp(model, state_features)"):
        jaxal.apprenticeship(KEY, (X, Y), DEMOS, model, FEATS, **SMALL)
    # solve and sample_trajectories need no features: the model goes in as it is.
    sol = jaxal.solve(model, jax.nn.one_hot(15, 16), gamma=0.9, n_sweeps=50)
    assert sol.policy.shape == (16,)
    assert jaxal.sample_trajectories(KEY, model, n=3, horizon=4).shape == (3, 4)


def test_checks_hold_under_jit_and_vmap():
    # Under jit the shapes are static, under vmap they are one instance's: the same line either way.
    bad = jnp.ones((4, 5, 2))
    with raises("demos_x: expected a float array [M, H, dx] with dx = 3", "got shape (4, 5, 2)"):
        jax.jit(lambda d: jaxal.apprenticeship(KEY, (X, Y), d, AGENT, FEATS, **SMALL).goal)(bad)
    keys = jax.random.split(KEY, 2)
    with raises("demos_x: expected a float array [M, H, dx] with dx = 3", "got shape (4, 5, 2)"):
        jax.vmap(lambda k: jaxal.apprenticeship(k, (X, Y), bad, AGENT, FEATS, **SMALL).goal)(keys)
    # ... and good input passes the same checks under vmap (one key per instance).
    goals = jax.vmap(lambda k: jaxal.apprenticeship(k, (X, Y), DEMOS, AGENT, FEATS, **SMALL).goal)(keys)
    assert goals.shape == (2,)


# ---------------------------------------------------------------------------------------------------------
# The other public functions


def test_fit_mapping_and_linear():
    with raises("y_pairs: expected a float array [n, dy] with n = 12 (from x_pairs)", "got shape (11, 2)"):
        jaxal.fit_mapping(X, Y[:11], key=KEY)
    with raises("x_pairs: expected a float array [n, dx]", "got shape (12,)"):
        jaxal.fit_mapping(X[:, 0], Y, key=KEY)
    with raises("sample_weight: expected a float array [n] with n = 12", "got shape (3,)"):
        jaxal.fit_mapping(X, Y, key=KEY, sample_weight=jnp.ones(3))
    with raises("lscde.sigma_grid: expected a float array [sigmas]", "got shape (2, 2)"):
        jaxal.fit_mapping(X, Y, key=KEY, config=jaxal.LSCDEConfig(sigma_grid=jnp.ones((2, 2))))
    with raises("invalid config: lscde.n_folds=13: at most the number of paired samples (12)"):
        jaxal.fit_mapping(X, Y, key=KEY, config=jaxal.LSCDEConfig(n_folds=13))
    with raises("key: expected one PRNG key"):
        jaxal.fit_mapping(X, Y, key=np.float32(1.0))
    with raises("y_pairs: expected a float array [n, dy] with n = 12 (from x_pairs)"):
        jaxal.fit_linear_mapping(X, Y[:3])
    with raises("x_pairs: expected a float array [n, dx]", "got list"):
        jaxal.fit_linear_mapping([[1.0], [2.0, 3.0]], Y)  # ragged


def test_features():
    with raises("state_features: expected a float array [S, dy]", "got shape (9,)"):
        jaxal.onehot_features(jnp.ones(9))
    with raises("centres: expected a float array [K, dy]", "got shape (9,)"):
        jaxal.rbf_features(jnp.ones(9), 1.0)
    with raises("width: expected a float array [dy] with dy = 2 (from centres)", "got shape (3,)"):
        jaxal.rbf_features(jnp.ones((9, 2)), jnp.ones(3))
    with raises("dy: expected an integer >= 1", "got 0"):
        jaxal.identity_features(0)


def test_tabular_mdp_and_grid():
    table = np.asarray(AGENT.next_state)[..., 0]
    with raises("next_state: a 3-D table (9, 9, 2) is a stochastic model [S, A, B]", "pass its probabilities prob"):
        jaxal.tabular_mdp(np.stack([table, table], axis=-1), AGENT.state_features)
    with raises("next_state: expected an integer array [S, A]", "float64"):
        jaxal.tabular_mdp(table.astype(float), AGENT.state_features)
    with raises("state_features: expected a float array [S, dy] with S = 9 (from next_state)", "got shape (8, 2)"):
        jaxal.tabular_mdp(table, AGENT.state_features[:8])
    with raises("initial: expected a float array [S] with S = 9", "got shape (3,)"):
        jaxal.tabular_mdp(table, AGENT.state_features, initial=np.ones(3))
    with raises("stay_action: expected -1 (none) or an action index in 0..8", "got 9"):
        jaxal.tabular_mdp(table, AGENT.state_features, stay_action=9)
    with raises("prob: expected a float array [S, A, B] with S = 9 (from next_state), A = 9 (from next_state), "
                "B = 1 (from next_state)", "got shape (9, 9, 2)"):
        jaxal.tabular_mdp(table[..., None], AGENT.state_features, prob=np.ones((9, 9, 2)))
    with raises("prob: the probabilities of state 0, action 0 sum to 0.5, not 1"):
        jaxal.tabular_mdp(table[..., None], AGENT.state_features, prob=np.full((9, 9, 1), 0.5))
    with raises("shape: expected a non-empty tuple of integers >= 1", "got (3, 0)"):
        jaxal.grid_mdp((3, 0))


def test_solvers_and_sampling():
    with raises("reward: expected a float array [S] with S = 9 (from agent_mdp.next_state)", "got shape (4,)"):
        jaxal.solve(AGENT, jnp.ones(4))
    with raises("reward: expected a float array [S] with S = 9 (from next_state)", "got shape (9, 1)"):
        jaxal.value_iteration(AGENT.next_state, jnp.ones((9, 1)))
    with raises("next_state: a 3-D table [S, A, B] is a stochastic model: pass prob"):
        jaxal.value_iteration(jnp.concatenate([AGENT.next_state] * 2, axis=-1), jnp.ones(9))
    with raises("policy: expected an integer array [S] with S = 9", "got shape (4,)"):
        jaxal.sample_trajectories(KEY, AGENT, n=2, horizon=3, policy=jnp.zeros(4, jnp.int32))
    with raises("policy: expected a boolean array [S, A] with S = 9 (from agent_mdp.next_state), A = 9",
                "got shape (9, 9) float32"):
        jaxal.sample_trajectories(KEY, AGENT, n=2, horizon=3, policy=jnp.ones((9, 9)))
    with raises("starts: expected an integer array [n] with n = 2 (from n)", "got shape (3,)"):
        jaxal.sample_trajectories(KEY, AGENT, n=2, horizon=3, starts=jnp.zeros(3, jnp.int32))
    with raises("horizon: expected an integer >= 1", "got 0"):
        jaxal.sample_trajectories(KEY, AGENT, n=2, horizon=0)


def test_trajectory_features_and_reirl():
    traj = jnp.zeros((5, 4), jnp.int32)
    with raises("trajectories: expected an integer array [N, H]", "float32"):
        jaxal.trajectory_features(AGENT, FEATS, traj.astype(jnp.float32))
    with raises("trajectories: expected an integer array [N, H]", "got shape (20,)"):
        jaxal.trajectory_features(AGENT, FEATS, traj.reshape(-1))
    F = jaxal.trajectory_features(AGENT, FEATS, traj)
    with raises("F: expected a float array [N, K] with K = 9 (from f_hat)", "got shape (5, 8)"):
        jaxal.reirl(jnp.ones(9), F[:, :8])
    with raises("f_hat: expected a float array [K]", "got shape (1, 9)"):
        jaxal.reirl(jnp.ones((1, 9)), F)
    counts = jaxal.trajectory_features(AGENT, FEATS, traj, implicit=True)
    with raises("F.discount: expected a float array [H] with H = 4 (from F.states)", "got shape (3,)"):
        jaxal.reirl(jnp.ones(9), counts._replace(discount=counts.discount[:3]))
    with raises("reirl.epsilon: expected a float array []", "got shape (2,)"):
        jaxal.reirl(jnp.ones(9), F, config=jaxal.REIRLConfig(epsilon=jnp.ones(2)))
    with raises("invalid config: reirl.tol=0.0: a tolerance in (0, 1]"):
        jaxal.reirl(jnp.ones(9), F, config=jaxal.REIRLConfig(tol=0.0))


def test_fit_coupled_mapping__unpaired_samples_named():
    # The coupling's own rules (ConfigError naming alignment.* / unpaired.*) are in tests/test_api_alignment.py.
    align = jaxal.AlignmentConfig(kind="fgw")
    with raises("unpaired: expected a tuple (x_u [m_x, dx], y_u [m_y, dy])", "got ArrayImpl"):
        jaxal.fit_coupled_mapping(X, Y, X, key=KEY, alignment=align)
    with raises("unpaired.y: expected a float array [m_y, dy] with dy = 2 (from y_pairs), got shape (20, 2) bool"):
        jaxal.fit_coupled_mapping(X, Y, (jnp.ones((20, DX)), jnp.ones((20, DY), bool)), key=KEY, alignment=align)
    with raises("sample_weight: expected a float array [n] with n = 12 (from x_pairs), got shape (3,)"):
        jaxal.fit_coupled_mapping(X, Y, (jnp.ones((20, DX)), jnp.ones((20, DY))), key=KEY, alignment=align,
                                  sample_weight=jnp.ones(3))


def test_every_public_function_is_covered():
    # Each lower-case callable jaxal exports is called with bad input above (or is jaxal.run: tests/test_run_api.py;
    # from_gymnasium / load_run: tests/test_gym.py, tests/test_bad_files.py).
    source = open(__file__).read()
    for name in jaxal.__all__:
        obj = getattr(jaxal, name)
        if callable(obj) and not name[0].isupper() and name not in ("run", "from_gymnasium", "load_run"):
            assert re.search(rf"jaxal\.{name}\(", source), name


@pytest.mark.parametrize("kw, line", [
    (dict(expectation="foo"), "expectation='foo': one of ['mean', 'density']"),
    (dict(lscde=jaxal.LSCDEConfig(score="foo")), "invalid config: lscde.score='foo': one of ['nll', 'squared']"),
    (dict(lscde=jaxal.LSCDEConfig(bandwidth="foo")),
     "invalid config: lscde.bandwidth='foo': one of ['shared', 'per_dim']"),
    (dict(mapping="foo"), "mapping='foo': 'lscde' or 'linear'"),
    (dict(mapping="Random"), "mapping='Random': 'lscde' or 'linear'"),
    (dict(reirl=jaxal.REIRLConfig(n_samples=0)), "invalid config: reirl.n_samples=0: an integer >= 1"),
    (dict(reirl=jaxal.REIRLConfig(n_iters=-1)), "invalid config: reirl.n_iters=-1: an integer >= 1 (the cap)"),
    (dict(reirl=jaxal.REIRLConfig(batch_layout="rows")),
     "invalid config: reirl.batch_layout='rows': one of ['auto', 'fold', 'fold_inner', 'map']"),
    (dict(lscde=jaxal.LSCDEConfig(n_kernels=0)), "invalid config: lscde.n_kernels=0: an integer >= 1"),
    (dict(vi=jaxal.VIConfig(n_sweeps=2.5)), "invalid config: vi.n_sweeps=2.5: an integer"),
    (dict(horizon=0), "horizon: expected None (the demonstrations' H) or an integer >= 1, got 0"),
])
def test_apprenticeship__static_settings_named(kw, line):
    settings = dict(SMALL)
    settings.update(kw)
    with raises(line):
        jaxal.apprenticeship(KEY, (X, Y), DEMOS, AGENT, FEATS, **settings)


@pytest.mark.parametrize("section, key, value", [
    ("lscde", "n_kernels", 0), ("lscde", "sigma_grid", (1.0, -0.5)), ("lscde", "score", "foo"),
    ("reirl", "gamma", 1.0), ("reirl", "epsilon", -1.0), ("reirl", "window", 0), ("reirl", "batch_layout", "x"),
    ("vi", "tol", 0.0), ("vi", "n_sweeps", 0),
])
def test_a_bad_setting_reads_the_same_line_from_the_api_and_the_command_line(section, key, value):
    from jaxal import config

    cls = {"lscde": jaxal.LSCDEConfig, "reirl": jaxal.REIRLConfig, "vi": jaxal.VIConfig}[section]
    with pytest.raises(ConfigError) as api:
        jaxal.apprenticeship(KEY, (X, Y), DEMOS, AGENT, FEATS, **{**SMALL, section: cls(**{key: value})})
    with pytest.raises(ConfigError) as cli:
        config.load({"domain": {"name": "grid3d2d"}, section: {key: list(value) if isinstance(value, tuple) else
                                                                value}})
    assert str(api.value) == str(cli.value)
