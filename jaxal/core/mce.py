"""Maximum causal entropy IRL (Ziebart, Bagnell, Dey 2010; docs/design.md 3.7) on a tabular model, for ONE instance.

The learner's model is a tabular MDP given as successor lists: from state s, action a leads to next_state[s, a, b]
with probability prob[s, a, b] (B = 1, prob = 1 for a deterministic next-state table). The reward is on states,
received in the current state, R(s) = theta^T psi(s), as everywhere in jaxal (``jaxal.core.mdp``).

The feature expectation f_hat that jaxal hands a reward stage is the mean over demonstrations of
sum_{t<H} gamma^t psi(s_t) over trajectories of H states from the start distribution d0. The model's feature
expectation is the same quantity, mu(theta) = sum_{t<H} gamma^t E_pi[psi(s_t)], under the maximum causal entropy
policy of the same finite horizon: the time-dependent soft policy of the soft Bellman recursion

    V_{H-1}(s) = R(s),   Q_t(s, a) = R(s) + gamma sum_b prob[s, a, b] V_{t+1}(next_state[s, a, b]),
    V_t(s) = log sum_a exp Q_t(s, a),   pi_t(a | s) = exp(Q_t(s, a) - V_t(s))     (t = H-2, ..., 0),

and the forward pass D_0 = d0, D_{t+1}(s') = sum_{s, a, b} D_t(s) pi_t(a | s) prob[s, a, b] [next = s'].
The dual g(theta) = theta^T f_hat - d0^T V_0 - eps |theta|_1 is concave, and grad (theta^T f_hat - d0^T V_0) =
f_hat - mu(theta) (Ziebart 2010, eq. 6.9 with discounting; tests/test_mce.py checks it against autodiff).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxal.core import defaults, tabular
from jaxal.core.irl_config import IRLConfig, MCEHyper, MCEStatic  # noqa: F401

# Why an instance stopped (``MCEResult.stop_reason``): the indices of REIRL's ``reirl.STOP_REASONS`` (cap,
# gradient, direction), so the engine counts both estimators' stops alike.
STOP_CAP = 0
STOP_GRADIENT = 1
STOP_DIRECTION = 2

OPTIMIZERS = defaults.MCE_OPTIMIZERS
PENALTIES = defaults.MCE_PENALTIES

# Defaults (irl.mce_* keys, ``IRLConfig``'s): measured on the grid in docs/design.md 3.7 and docs/bench.md 4b.
LEARNING_RATE = IRLConfig.mce_learning_rate
TOL = IRLConfig.mce_tol
N_ITERS = IRLConfig.mce_n_iters
DIRECTION_TOL = IRLConfig.mce_direction_tol  # REIRL's: theta / |theta| moved at most this over WINDOW iterations
WINDOW = 25


class TabularModel(NamedTuple):
    """The learner's model for MCE IRL (what a tabular ``Domain.tabular_model`` returns): the learner's
    ``tabular.TabularMDP`` (successor lists, probabilities, the demonstrations' start distribution d0) and the
    reward features of its states, which are not part of an MDP."""

    mdp: tabular.TabularMDP
    psi: jax.Array | None  # [S, K] reward features of every state; None: one-hot (psi = I, K = S)

    @property
    def next_state(self) -> jax.Array:  # [S, A, B] int32 successors
        return self.mdp.next_state

    @property
    def prob(self) -> jax.Array:  # [S, A, B] their probabilities (rows sum to 1 over b)
        return self.mdp.prob

    @property
    def d0(self) -> jax.Array:  # [S] start distribution of the demonstrations
        return self.mdp.initial


class MCEResult(NamedTuple):
    """Outcome of one MCE IRL run (the fields the engine reads from REIRL's result, without its line search)."""

    theta: jax.Array  # [K] reward weights, R_hat(s) = theta^T psi(s)
    theta_half: jax.Array  # [K] theta at the largest power of two <= half the iterations used; theta_0 below 2
    grad_norm: jax.Array  # [] final proximal-gradient norm |theta - prox(theta + lr grad)| / lr
    step: jax.Array  # [] the optimiser's learning rate
    nonfinite_steps: jax.Array  # [] int32 iterations whose gradient was not finite (the step was refused)
    n_iters: jax.Array  # [] int32 iterations used
    stop_reason: jax.Array  # [] int32 index into reirl.STOP_REASONS (cap, gradient or direction)
    n_evals: jax.Array  # [] int32 gradient evaluations (one soft value iteration and one forward pass each)


def state_reward(model: TabularModel, theta: jax.Array) -> jax.Array:
    """R(s) = theta^T psi(s) -> [S]."""
    return theta if model.psi is None else model.psi @ theta


def features_of(model: TabularModel, visits: jax.Array) -> jax.Array:
    """sum_s visits(s) psi(s) -> [K]."""
    return visits if model.psi is None else visits @ model.psi


def soft_backup(model: TabularModel, reward: jax.Array, V_next: jax.Array, gamma: jax.Array) -> jax.Array:
    """Q(s, a) = R(s) + gamma sum_b prob[s, a, b] V_next(next_state[s, a, b]) -> [S, A]."""
    return reward[:, None] + gamma * jnp.sum(model.prob * V_next[model.next_state], axis=-1)


def next_values(model: TabularModel, reward: jax.Array, gamma: jax.Array, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The finite-horizon soft Bellman recursion (module doc) -> (V_0 [S], V_{t+1} for t = 0..H-2 [H-1, S]).

    Only the values are kept ([H-1, S]); the policies are recomputed from them where they are used
    (``policy_from_values``): under vmap a stacked [H-1, S, A] policy was the slowest part of an iteration."""

    def step(V_next, _):
        V = jax.nn.logsumexp(soft_backup(model, reward, V_next, gamma), axis=1)
        return V, V_next

    return jax.lax.scan(step, reward, None, length=horizon - 1, reverse=True)


def policy_from_values(model: TabularModel, reward: jax.Array, V_next: jax.Array, gamma: jax.Array) -> jax.Array:
    """log pi_t(a | s) = Q_t(s, a) - logsumexp_a Q_t(s, a), Q_t from V_{t+1} -> [S, A]."""
    Q = soft_backup(model, reward, V_next, gamma)
    return Q - jax.nn.logsumexp(Q, axis=1, keepdims=True)


def soft_value_iteration(model: TabularModel, reward: jax.Array, gamma: jax.Array,
                         horizon: int) -> tuple[jax.Array, jax.Array]:
    """(V_0 [S], log pi [H-1, S, A] for t = 0..H-2): the soft policies of the recursion, stacked."""
    V0, V_next = next_values(model, reward, gamma, horizon)
    return V0, jax.vmap(lambda v: policy_from_values(model, reward, v, gamma))(V_next)


def _push_forward(model: TabularModel, D: jax.Array, log_pi: jax.Array) -> jax.Array:
    """D_{t+1}(s') = sum_{s, a, b} D_t(s) pi_t(a | s) prob[s, a, b] [next_state[s, a, b] = s'], a scatter-add
    over the successor lists (no dense [S, A, S] transition tensor)."""
    flow = D[:, None, None] * jnp.exp(log_pi)[:, :, None] * model.prob
    return jnp.zeros(D.shape, D.dtype).at[model.next_state].add(flow)


def _discounted_sum(model: TabularModel, Ds: jax.Array, gamma: jax.Array) -> jax.Array:
    discount = gamma ** jnp.arange(1, Ds.shape[0] + 1, dtype=model.d0.dtype)
    return model.d0 + discount @ Ds


def visitation(model: TabularModel, log_pi: jax.Array, gamma: jax.Array) -> jax.Array:
    """Discounted state visitation sum_{t<H} gamma^t D_t(s) of given policies log pi [H-1, S, A] from d0 -> [S]."""

    def step(D, lp):
        D_next = _push_forward(model, D, lp)
        return D_next, D_next

    _, Ds = jax.lax.scan(step, model.d0, log_pi)
    return _discounted_sum(model, Ds, gamma)


def soft_visitation(model: TabularModel, reward: jax.Array, gamma: jax.Array, horizon: int) -> jax.Array:
    """``visitation`` of the soft policies of ``reward`` (recomputed per step from the kept values) -> [S]."""
    _, V_next = next_values(model, reward, gamma, horizon)
    return visitation_from_values(model, reward, V_next, gamma)


def visitation_from_values(model: TabularModel, reward: jax.Array, V_next: jax.Array, gamma: jax.Array) -> jax.Array:
    """The forward pass of ``soft_visitation`` from the values ``next_values`` returned for ``reward`` -> [S]."""

    def step(D, v):
        D_next = _push_forward(model, D, policy_from_values(model, reward, v, gamma))
        return D_next, D_next

    _, Ds = jax.lax.scan(step, model.d0, V_next)
    return _discounted_sum(model, Ds, gamma)


def expected_features(model: TabularModel, theta: jax.Array, gamma: jax.Array, horizon: int) -> jax.Array:
    """mu(theta) = sum_{t<H} gamma^t E_pi[psi(s_t)] under the soft policy of R = theta^T psi -> [K]."""
    return features_of(model, soft_visitation(model, state_reward(model, theta), gamma, horizon))


def gradient(f_hat: jax.Array, model: TabularModel, theta: jax.Array, gamma: jax.Array, horizon: int) -> jax.Array:
    """The gradient of the smooth dual, f_hat - mu(theta) -> [K]."""
    return f_hat - expected_features(model, theta, gamma, horizon)


def smooth_dual(f_hat: jax.Array, model: TabularModel, theta: jax.Array, gamma: jax.Array,
                horizon: int) -> jax.Array:
    """theta^T f_hat - d0^T V_0(theta): the dual without the penalty (its gradient is ``gradient``)."""
    V0, _ = next_values(model, state_reward(model, theta), gamma, horizon)
    return theta @ f_hat - model.d0 @ V0


def soft_threshold(z: jax.Array, tau: jax.Array) -> jax.Array:
    """prox of tau |.|_1."""
    return jnp.sign(z) * jnp.maximum(jnp.abs(z) - tau, 0.0)


def _optimizer(name: str, learning_rate: jax.Array) -> optax.GradientTransformation:
    if name == "adam":
        return optax.adam(learning_rate)
    if name in ("sgd", "fista"):  # "fista" takes its own steps (its optimiser state stays unused)
        return optax.sgd(learning_rate)
    raise ValueError(f"irl.mce_optimizer={name!r} is not one of {OPTIMIZERS}")


def mce_irl(f_hat: jax.Array, model: TabularModel, gamma: jax.Array, hyper: MCEHyper,
            static: MCEStatic) -> MCEResult:
    """Ascend the MCE dual from theta_0 = 0 until converged (docs/design.md 3.7, docs/bench.md 4b).

    Each iteration takes the smooth gradient g = f_hat - mu(y) (minus eps y for ``penalty="l2"``) at a point y and a
    step of the learning rate lr, then for ``penalty="l1"`` the proximal map of lr eps |.|_1 (soft thresholding):
      * ``"fista"`` (default): accelerated proximal gradient ascent (Beck and Teboulle 2009), y = theta +
        (m_k - 1) / m_(k+1) (theta - theta_prev), m_(k+1) = (1 + sqrt(1 + 4 m_k^2)) / 2, theta+ = prox(y + lr g).
        No restart: where the dual is unbounded (below) the momentum is what carries theta along its ray fast
        enough for the direction to settle within the cap; a gradient restart (O'Donoghue and Candes 2015) stopped
        it there, and a function-value restart, or a backtracking line search on the dual, needs the dual's rise
        near the maximum, which float32 cannot resolve (docs/bench.md 4b measures all three);
      * ``"sgd"`` / ``"adam"``: an optax step on -g at y = theta (exact proximal gradient ascent for sgd).
    Stops at the first iteration whose proximal-gradient norm G = |prox(y + lr g) - y| / lr is at most tol |f_hat|
    (then theta is kept), or where, at a multiple of WINDOW iterations from the second on, theta / |theta| moved at
    most ``direction_tol`` over the window (REIRL's direction rule: where f_hat lies farther than eps outside what
    the model can reach the dual is unbounded, theta runs along a ray, G stays away from 0, and only the
    direction, which fixes every quantity the engine computes from R_hat, has a limit; 0 switches the rule off),
    or after ``n_iters`` iterations. A non-finite gradient refuses the step and is counted.
    """
    if static.penalty not in PENALTIES:
        raise ValueError(f"irl.mce_penalty={static.penalty!r} is not one of {PENALTIES}")
    if static.optimizer not in OPTIMIZERS:
        raise ValueError(f"irl.mce_optimizer={static.optimizer!r} is not one of {OPTIMIZERS}")
    if static.horizon < 1:
        raise ValueError(f"horizon={static.horizon} must be >= 1")
    if not static.direction_tol >= 0:
        raise ValueError(f"irl.mce_direction_tol={static.direction_tol!r} must be >= 0 (0: off)")
    dtype = f_hat.dtype
    H = static.horizon
    lr = jnp.asarray(hyper.learning_rate, dtype)
    eps = jnp.asarray(hyper.epsilon, dtype)
    gamma = jnp.asarray(gamma, dtype)
    fista = static.optimizer == "fista"
    opt = _optimizer(static.optimizer, lr)
    grad_tol = static.tol * jnp.linalg.norm(f_hat)
    l1, l2 = static.penalty == "l1", static.penalty == "l2"

    def ascent(theta):
        # One soft value iteration and its forward pass (``gradient`` would run the value iteration twice).
        reward = state_reward(model, theta)
        _, V_next = next_values(model, reward, gamma, H)
        g = f_hat - features_of(model, visitation_from_values(model, reward, V_next, gamma))
        return g - eps * theta if l2 else g

    def prox(z, t):
        return soft_threshold(z, t * eps) if l1 else z

    def mapping_norm(theta, g):
        if not l1:
            return jnp.linalg.norm(g)
        return jnp.linalg.norm(soft_threshold(theta + lr * g, lr * eps) - theta) / lr

    class Carry(NamedTuple):
        it: jax.Array
        theta: jax.Array
        theta_prev: jax.Array
        momentum: jax.Array  # FISTA's m_k (1: none)
        opt_state: optax.OptState
        u_window: jax.Array  # theta / |theta| at the last direction check
        snap: jax.Array
        snap_prev: jax.Array
        nonfinite: jax.Array
        evals: jax.Array
        reason: jax.Array  # -1 while running

    def iteration(c: Carry) -> Carry:
        if fista:
            momentum = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * c.momentum * c.momentum))
            y = c.theta + (c.momentum - 1.0) / momentum * (c.theta - c.theta_prev)
        else:
            momentum, y = c.momentum, c.theta
        g = ascent(y)
        finite = jnp.all(jnp.isfinite(g))
        g = jnp.where(finite, g, 0.0)
        gnorm = mapping_norm(y, g)
        if fista:
            theta, opt_state = prox(y + lr * g, lr), c.opt_state
        else:
            updates, opt_state = opt.update(-g, c.opt_state, c.theta)
            theta = prox(c.theta + updates, lr)
        converged = finite & (gnorm <= grad_tol)
        move = finite & ~converged
        theta = jnp.where(move, theta, c.theta)
        opt_state = jax.tree.map(lambda a, b: jnp.where(move, a, b), opt_state, c.opt_state)
        # Momentum restarts only after a refused step (see the docstring: no restart on the dual's value).
        momentum = jnp.where(move, momentum, jnp.ones_like(momentum))
        theta_prev = jnp.where(move, c.theta, theta)
        # A refused step counts as an iteration for the cap, so a non-finite gradient cannot loop for ever.
        it = c.it + (move | ~finite).astype(jnp.int32)
        norm = jnp.linalg.norm(theta)
        u = theta / jnp.where(norm > 0, norm, 1.0)
        check = move & ((it % WINDOW) == 0)
        stalled = check & (c.it >= WINDOW) & (jnp.linalg.norm(u - c.u_window) <= static.direction_tol)
        stalled = stalled & (static.direction_tol > 0)
        reason = jnp.where(converged, STOP_GRADIENT,
                           jnp.where(stalled, STOP_DIRECTION, jnp.where(it >= static.n_iters, STOP_CAP, -1)))
        pow2 = move & ((it & (it - 1)) == 0)
        return Carry(it, theta, theta_prev, momentum, opt_state, jnp.where(check, u, c.u_window),
                     jnp.where(pow2, theta, c.snap), jnp.where(pow2, c.snap, c.snap_prev),
                     c.nonfinite + (~finite).astype(jnp.int32), c.evals + 1, reason.astype(jnp.int32))

    theta0 = jnp.zeros_like(f_hat)
    carry0 = Carry(jnp.int32(0), theta0, theta0, jnp.ones((), dtype), opt.init(theta0), theta0, theta0, theta0,
                   jnp.int32(0), jnp.int32(0), jnp.int32(-1))
    out = jax.lax.while_loop(lambda c: c.reason < 0, iteration, carry0)
    # The norm at the returned theta (the last iteration measured it at y, before its step).
    grad_norm = mapping_norm(out.theta, ascent(out.theta))
    return MCEResult(out.theta, out.snap_prev, grad_norm, lr, out.nonfinite, out.it, out.reason, out.evals)
