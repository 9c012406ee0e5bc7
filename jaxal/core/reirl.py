"""Relative Entropy IRL (Boularias, Kober, Peters 2011; paper sec. III-D; DESIGN 3.3).

REIRL maximises the dual

    g(theta) = theta^T f_hat - log( (1/N) sum_i exp(theta^T f_i) ) - eps |theta|_1

over sampled trajectory feature counts f_i (rows of F). With a uniform sampling policy every importance
weight is 1, so the gradient of the smooth part is f_hat - softmax(F theta)^T F. The eps term is handled by
its exact proximal map (soft thresholding), with a bounded backtracking line search that restarts from the
same initial step every iteration and never grows past it (a growing step overflows where the dual is
unbounded; a fixed step oscillates where the curvature is large).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

# Line-search candidates per [chunk, K] x [K, N] product (``reirl``'s ``chunk``): on the grid's 15 vmapped
# instances, 4 at a time took 1.07 products an iteration (the plain ladder, one halving per product, took 3.5, as
# the vmapped loop waits for the slowest instance); measured in docs/bench.md.
LADDER_CHUNK = 4


class VisitCounts(NamedTuple):
    """The feature matrix F of one-hot features, kept implicit as the trajectories themselves.

    F[i, s] = sum_t gamma^t [states[i, t] = s]. With many states (3344 on the arms) the dense F is mostly
    zeros, and F theta is a gather of theta along the trajectories, F^T p a scatter-add.
    """

    states: jax.Array  # [N, H] int32 visited states
    discount: jax.Array  # [H] gamma^t


def n_rows(F) -> int:
    """N, the number of sampled trajectories."""
    return F.states.shape[0] if isinstance(F, VisitCounts) else F.shape[0]


def counts_dtype(F):
    return F.discount.dtype if isinstance(F, VisitCounts) else F.dtype


def apply(F, theta: jax.Array) -> jax.Array:
    """F theta: theta [..., K] -> logits [..., N], for a dense F [N, K] or ``VisitCounts``."""
    if isinstance(F, VisitCounts):
        return theta[..., F.states] @ F.discount
    return theta @ F.T


def apply_transpose(F, p: jax.Array, n_features: int) -> jax.Array:
    """F^T p: weights p [N] over trajectories -> [K]."""
    if isinstance(F, VisitCounts):
        contrib = p[:, None] * F.discount[None, :]
        return jnp.zeros((n_features,), contrib.dtype).at[F.states].add(contrib)
    return p @ F


def mean_counts(F, n_features: int) -> jax.Array:
    """(1/N) sum_i F_i: the empirical feature expectation of the trajectories behind F -> [K]."""
    n = n_rows(F)
    return apply_transpose(F, jnp.full((n,), 1.0 / n, counts_dtype(F)), n_features)


class REIRLResult(NamedTuple):
    """Outcome of one REIRL run."""

    theta: jax.Array  # [K] reward weights, R_hat(s) = theta^T psi(y(s))
    theta_half: jax.Array  # [K] theta after half the iterations (for the stability of argmax R_hat)
    grad_norm: jax.Array  # [] final proximal-gradient norm |theta - prox(theta + t grad)| / t
    step: jax.Array  # [] step accepted at the last iteration
    nonfinite_steps: jax.Array  # [] int32 iterations whose candidate was not finite (the step was refused)
    ladder_chunks: jax.Array  # [] mean number of candidate chunks evaluated per iteration (line-search cost)


def smooth_dual(theta: jax.Array, f_hat: jax.Array, F) -> jax.Array:
    """Smooth part of the REIRL dual: theta^T f_hat - logsumexp(F theta) + log N."""
    return theta @ f_hat - jax.nn.logsumexp(apply(F, theta)) + jnp.log(n_rows(F))


def smooth_grad(theta: jax.Array, f_hat: jax.Array, F) -> jax.Array:
    """Gradient of ``smooth_dual``: f_hat - softmax(F theta)^T F (all importance weights 1)."""
    return f_hat - apply_transpose(F, jax.nn.softmax(apply(F, theta)), theta.shape[0])


def soft_threshold(z: jax.Array, tau: jax.Array) -> jax.Array:
    """prox of tau |.|_1: sign(z) max(|z| - tau, 0)."""
    return jnp.sign(z) * jnp.maximum(jnp.abs(z) - tau, 0.0)


def reirl(
    f_hat: jax.Array,
    F,
    epsilon: jax.Array,
    step_size: jax.Array,
    n_iters: int,
    max_backtracks: int,
    chunk: int = LADDER_CHUNK,
) -> REIRLResult:
    """Proximal gradient ascent on the REIRL dual from theta_0 = 0 (DESIGN 3.3).

    Written for one f_hat. Under ``jax.vmap`` a batching rule lays the batch out for the machine: vmapped
    f_hats that share one F (conditions and methods of a repetition) become one [B, K] x [K, N] product per
    step, and vmapped feature matrices (repetitions) are looped over with ``lax.map``, so each F stays in
    cache for all its iterations instead of streaming every F through memory at every iteration (twice as
    fast on a 2-core CPU, measured). The numbers are those of the plain vmap.

    Each iteration tries t = step_size, step_size/2, ... (at most ``max_backtracks`` halvings) and takes the
    first t whose prox step satisfies the sufficient-increase condition of the smooth part
    s(theta+) >= s(theta) + grad^T d - |d|^2 / 2t, d = theta+ - theta; if none does, the smallest t.
    The candidates are evaluated ``chunk`` at a time (one [chunk, K] x [K, N] product) until one passes, so
    an iteration that accepts an early step costs one chunk instead of the whole ladder; the accepted step
    is the same as evaluating the ladder one halving at a time.

    Args:
      f_hat: [K] feature expectation of the demonstrations (discounted counts, sec. II).
      F: [N, K] discounted feature counts of the N sampled trajectories (dense, or ``VisitCounts``).
      epsilon: [] margin eps of eq. (1). step_size: [] initial step t0. (Dynamic: traced.)
      n_iters, max_backtracks: static loop lengths; chunk: static candidates per product.
    Returns:
      REIRLResult.
    """
    multi = _multi_fn(int(n_iters), int(max_backtracks), int(chunk))
    out = multi(f_hat[None], F, jnp.asarray(epsilon), jnp.asarray(step_size))
    return jax.tree.map(lambda a: a[0], out)


def _true_like(tree):
    return jax.tree.map(lambda _: True, tree)


@functools.cache
def _multi_fn(n_iters: int, max_backtracks: int, chunk: int):
    """REIRL for f_hats [B, K] sharing F, as a custom_vmap with the batch layout of ``reirl``'s docstring."""
    single = functools.partial(_reirl_single, n_iters=n_iters, max_backtracks=max_backtracks, chunk=chunk)

    def plain(f_hats, F, epsilon, step_size):
        return jax.vmap(single, in_axes=(0, None, None, None))(f_hats, F, epsilon, step_size)

    @jax.custom_batching.custom_vmap
    def multi(f_hats, F, epsilon, step_size):
        return plain(f_hats, F, epsilon, step_size)

    @multi.def_vmap
    def multi_batched(axis_size, in_batched, f_hats, F, epsilon, step_size):
        f_b, F_b, eps_b, step_b = in_batched
        f_hats = f_hats if f_b else jnp.broadcast_to(f_hats, (axis_size,) + f_hats.shape)
        if eps_b or step_b:  # swept hyperparameters: nothing shared to exploit
            axes = (0, jax.tree.map(lambda b: 0 if b else None, F_b), 0 if eps_b else None, 0 if step_b else None)
            out = jax.vmap(plain, in_axes=axes)(f_hats, F, epsilon, step_size)
            return out, _true_like(out)
        if not any(jax.tree.leaves(F_b)):
            # Fold the new axis into the instance axis (and call ``multi`` again, so outer vmaps fold too).
            flat = f_hats.reshape((-1, f_hats.shape[-1]))
            out = multi(flat, F, epsilon, step_size)
            out = jax.tree.map(lambda a: a.reshape((axis_size, f_hats.shape[1]) + a.shape[1:]), out)
            return out, _true_like(out)
        F = jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + a.shape), F, F_b)
        out = jax.lax.map(lambda args: multi(args[0], args[1], epsilon, step_size), (f_hats, F))
        return out, _true_like(out)

    return multi


def _reirl_single(
    f_hat: jax.Array,
    F,
    epsilon: jax.Array,
    step_size: jax.Array,
    n_iters: int,
    max_backtracks: int,
    chunk: int = LADDER_CHUNK,
) -> REIRLResult:
    dtype = counts_dtype(F)
    n_features = f_hat.shape[0]
    log_n = jnp.log(jnp.asarray(n_rows(F), dtype))
    n_cand = max_backtracks + 1
    n_chunks = -(-n_cand // chunk)
    ladder = jnp.arange(n_chunks * chunk)
    ts_all = step_size * 0.5 ** jnp.minimum(ladder, max_backtracks).astype(dtype)  # [n_chunks * chunk]

    eps32 = jnp.finfo(dtype).eps

    def rounding(theta, lse):
        # The float error of evaluating s: near the optimum the true increase drops below it, and without
        # this slack the test fails on rounding alone and every iteration runs the whole ladder.
        return 16.0 * eps32 * (jnp.abs(theta @ f_hat) + jnp.abs(lse) + log_n)

    def iteration(carry, _):
        # The carry holds the accepted candidate's logits F theta and their logsumexp, so the gradient's
        # softmax is one exp and the dual at theta is never recomputed.
        theta, logits, lse, s0 = carry
        grad = f_hat - apply_transpose(F, jnp.exp(logits - lse), n_features)
        slack = rounding(theta, lse)

        def try_chunk(state):
            i = state[0]
            js = i * chunk + jnp.arange(chunk)
            ts = jax.lax.dynamic_slice(ts_all, (i * chunk,), (chunk,))
            cand = soft_threshold(theta[None, :] + ts[:, None] * grad[None, :], (ts * epsilon)[:, None])
            cand_logits = apply(F, cand)  # [chunk, N]
            cand_lse = jax.nn.logsumexp(cand_logits, axis=-1)
            s_cand = cand @ f_hat - cand_lse + log_n
            d = cand - theta[None, :]
            bound = s0 + d @ grad - jnp.sum(d * d, axis=1) / (2.0 * ts) - slack
            finite = jnp.isfinite(s_cand) & jnp.all(jnp.isfinite(cand_logits), axis=1)
            ok = ((s_cand >= bound) & finite) | (js == max_backtracks)
            ok = ok & (js <= max_backtracks)
            pick = jnp.argmax(ok)
            picked = (cand[pick], cand_logits[pick], cand_lse[pick], s_cand[pick])
            return (i + 1, jnp.any(ok), picked, (ts[pick], finite[pick]))

        def not_done(state):
            return ~state[1]

        init = (jnp.int32(0), jnp.bool_(False), (theta, logits, lse, s0), (step_size, jnp.bool_(True)))
        n_tried, _, picked, (t, finite) = jax.lax.while_loop(not_done, try_chunk, init)
        # A candidate that overflowed is refused: keep the iterate (and count it).
        new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), picked, (theta, logits, lse, s0))
        return new, (t, ~finite, n_tried)

    theta0 = jnp.zeros_like(f_hat)
    logits0 = jnp.zeros(n_rows(F), dtype)
    lse0 = jax.nn.logsumexp(logits0)
    carry0 = (theta0, logits0, lse0, theta0 @ f_hat - lse0 + log_n)
    half = n_iters // 2
    carry_half, (_, bad1, tried1) = jax.lax.scan(iteration, carry0, None, length=half)
    (theta, _, _, _), (steps, bad2, tried2) = jax.lax.scan(iteration, carry_half, None, length=n_iters - half)
    t_last = steps[-1]
    grad = smooth_grad(theta, f_hat, F)
    prox = soft_threshold(theta + t_last * grad, t_last * epsilon)
    grad_norm = jnp.linalg.norm(prox - theta) / t_last
    nonfinite = (jnp.sum(bad1) + jnp.sum(bad2)).astype(jnp.int32)
    chunks = (jnp.sum(tried1) + jnp.sum(tried2)) / n_iters
    return REIRLResult(theta, carry_half[0], grad_norm, t_last, nonfinite, chunks)
