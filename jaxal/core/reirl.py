"""Relative Entropy IRL (Boularias, Kober, Peters 2011; paper sec. III-D; docs/design.md 3.3).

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

from jaxal.core.reirl_config import BATCH_LAYOUTS, REIRLConfig, REIRLHyper, REIRLStatic  # noqa: F401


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


# Why an instance stopped (``REIRLResult.stop_reason``).
STOP_CAP = 0  # it ran n_iters iterations (the cap)
STOP_GRADIENT = 1  # the proximal-gradient mapping norm fell below tol |f_hat| (a bounded dual's maximiser)
STOP_DIRECTION = 2  # theta / |theta| moved less than direction_tol over a window (an unbounded dual's ray)
STOP_REASONS = ("cap", "gradient", "direction")

# Defaults of the line search and the stopping rules (``REIRLConfig``'s, named for the tests and the bench).
LADDER_CHUNK = REIRLConfig.ladder_chunk
TOL = REIRLConfig.tol
DIRECTION_TOL = REIRLConfig.direction_tol
WINDOW = REIRLConfig.window
# The rounding floor of the gradient rule applies where G <= FLOOR_SCOPE |f_hat| (near a bounded dual's maximiser).
FLOOR_SCOPE = 1e-2


class REIRLResult(NamedTuple):
    """Outcome of one REIRL run."""

    theta: jax.Array  # [K] reward weights, R_hat(s) = theta^T psi(y(s))
    theta_half: jax.Array  # [K] theta at the largest power of two <= half the iterations used; theta_0 below 2
    grad_norm: jax.Array  # [] final proximal-gradient norm |theta - prox(theta + t grad)| / t
    step: jax.Array  # [] step accepted at the last iteration
    nonfinite_steps: jax.Array  # [] int32 iterations whose candidate was not finite (the step was refused)
    ladder_chunks: jax.Array  # [] mean number of candidate chunks evaluated per iteration (line-search cost)
    n_iters: jax.Array  # [] int32 iterations used
    stop_reason: jax.Array  # [] int32 index into STOP_REASONS


def smooth_dual(theta: jax.Array, f_hat: jax.Array, F) -> jax.Array:
    """Smooth part of the REIRL dual: theta^T f_hat - logsumexp(F theta) + log N."""
    return theta @ f_hat - jax.nn.logsumexp(apply(F, theta)) + jnp.log(n_rows(F))


def smooth_grad(theta: jax.Array, f_hat: jax.Array, F) -> jax.Array:
    """Gradient of ``smooth_dual``: f_hat - softmax(F theta)^T F (all importance weights 1)."""
    return f_hat - apply_transpose(F, jax.nn.softmax(apply(F, theta)), theta.shape[0])


def soft_threshold(z: jax.Array, tau: jax.Array) -> jax.Array:
    """prox of tau |.|_1: sign(z) max(|z| - tau, 0)."""
    return jnp.sign(z) * jnp.maximum(jnp.abs(z) - tau, 0.0)


_DEFAULT_STATIC = REIRLStatic()


def reirl(f_hat: jax.Array, F, hyper: REIRLHyper, static: REIRLStatic = _DEFAULT_STATIC) -> REIRLResult:
    """Accelerated proximal gradient ascent on the REIRL dual from theta_0 = 0, until converged (docs/design.md 3.3).

    FISTA (Beck and Teboulle 2009) with the function-value adaptive restart of O'Donoghue and Candes (2015): each
    iteration takes the prox step from the extrapolated point y = theta + beta (theta - theta_prev), and the
    momentum is reset whenever the dual g decreased. ``accelerate=False`` is plain proximal gradient (y = theta).
    F is linear, so F y is the same combination of the carried F theta and F theta_prev: momentum costs no product.

    Each iteration tries t = step_size, step_size/2, ... (at most ``max_backtracks`` halvings) and takes the
    first t whose prox step from y satisfies the sufficient-increase condition of the smooth part
    s(theta+) >= s(y) + grad^T d - |d|^2 / 2t, d = theta+ - y; if none does, the smallest t. The step never
    grows past t0 (a growing step overflows where the dual is unbounded). The candidates are evaluated ``chunk``
    at a time (one [chunk, K] x [K, N] product) until one passes; the accepted step is the same as evaluating the
    ladder one halving at a time.

    Stopping rules, per instance (the first that holds; ``n_iters`` is the cap):
      * gradient: G = |theta+ - y| / t <= tol |f_hat|, the proximal-gradient mapping relative to the scale of the
        dual's gradient (a bounded dual's maximiser), or G <= sqrt(2 r / t) with r the rounding slack of the
        sufficient-increase test and G <= 1e-2 |f_hat|: the step's guaranteed increase t G^2 / 2 is then below the
        float resolution of the dual, and further iterations move theta by rounding noise (float32 reaches this);
      * direction: every ``window`` iterations, |u - u_prev| <= direction_tol for u = theta / |theta| and u_prev
        its value a window before. Where the dual is unbounded (f_hat farther than eps outside the samples' hull)
        theta grows along a ray and only its direction has a limit; every quantity computed from R_hat (argmax,
        greedy policy, a max-normalised reward) is invariant to theta's scale, so the direction is the result.

    Written for one f_hat. Under ``jax.vmap`` a batching rule lays the batch out for the machine
    (``static.batch_layout``, one of ``BATCH_LAYOUTS``): by default, for a dense F the innermost vmapped axis of
    f_hats sharing F (the experiment's conditions) becomes one [B, K] x [K, N] product per step, and every other
    axis, and every axis over ``VisitCounts``, is looped over with ``lax.map``, so each F stays in cache and each
    loop stops when its own instances have, instead of all waiting for the slowest (measured in docs/design.md
    3.3). The numbers are those of the plain vmap, up to the rounding of a product over more rows.

    Args:
      f_hat: [K] feature expectation of the demonstrations (discounted counts, sec. II).
      F: [N, K] discounted feature counts of the N sampled trajectories (dense, or ``VisitCounts``).
      hyper: the margin eps and the initial step t0 (``REIRLHyper``, traced).
      static: the cap, the line search and the stopping rules (``REIRLStatic``).
    Returns:
      REIRLResult.
    """
    st = static
    multi = _multi_fn(int(st.n_iters), int(st.max_backtracks), int(st.ladder_chunk), float(st.tol),
                      float(st.direction_tol), int(st.window), bool(st.accelerate), bool(st.until_converged),
                      str(st.batch_layout))
    out = multi(f_hat[None], F, jnp.asarray(hyper.epsilon), jnp.asarray(hyper.step_size))
    return jax.tree.map(lambda a: a[0], out)


def _true_like(tree):
    return jax.tree.map(lambda _: True, tree)


@functools.cache
def _multi_fn(n_iters: int, max_backtracks: int, chunk: int, tol: float, direction_tol: float, window: int,
              accelerate: bool, until_converged: bool, layout: str):
    """REIRL for f_hats [B, K] sharing F, as a custom_vmap with the batch layout of ``reirl``'s docstring."""
    if layout not in BATCH_LAYOUTS:
        raise ValueError(f"reirl.batch_layout={layout!r} is not one of {BATCH_LAYOUTS}")
    single = functools.partial(_reirl_single, n_iters=n_iters, max_backtracks=max_backtracks, chunk=chunk, tol=tol,
                               direction_tol=direction_tol, window=window, accelerate=accelerate,
                               until_converged=until_converged)

    def plain(f_hats, F, epsilon, step_size):
        return jax.vmap(single, in_axes=(0, None, None, None))(f_hats, F, epsilon, step_size)

    def swept(in_batched, f_hats, F, epsilon, step_size):
        # Swept hyperparameters: nothing shared to exploit.
        _, F_b, eps_b, step_b = in_batched
        axes = (0, jax.tree.map(lambda b: 0 if b else None, F_b), 0 if eps_b else None, 0 if step_b else None)
        out = jax.vmap(plain, in_axes=axes)(f_hats, F, epsilon, step_size)
        return out, _true_like(out)

    def looped(fn, in_batched, axis_size, f_hats, F, epsilon, step_size):
        # One loop per entry of the new axis (lax.map), each calling ``fn`` on its own f_hats (and F).
        F_b = in_batched[1]
        if not any(jax.tree.leaves(F_b)):
            out = jax.lax.map(lambda f: fn(f, F, epsilon, step_size), f_hats)
            return out, _true_like(out)
        F = jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + a.shape), F, F_b)
        out = jax.lax.map(lambda args: fn(args[0], args[1], epsilon, step_size), (f_hats, F))
        return out, _true_like(out)

    def folded(fn, axis_size, f_hats, F, epsilon, step_size):
        # The new axis joins the instance axis: one loop, one [B, K] x [K, N] product per step.
        flat = f_hats.reshape((-1, f_hats.shape[-1]))
        out = fn(flat, F, epsilon, step_size)
        out = jax.tree.map(lambda a: a.reshape((axis_size, f_hats.shape[1]) + a.shape[1:]), out)
        return out, _true_like(out)

    def prepare(axis_size, in_batched, f_hats):
        return f_hats if in_batched[0] else jnp.broadcast_to(f_hats, (axis_size,) + f_hats.shape)

    @jax.custom_batching.custom_vmap
    def multi(f_hats, F, epsilon, step_size):
        return plain(f_hats, F, epsilon, step_size)

    @jax.custom_batching.custom_vmap
    def group(f_hats, F, epsilon, step_size):  # instances folded by the innermost axis: every outer axis loops
        return plain(f_hats, F, epsilon, step_size)

    @multi.def_vmap
    def multi_batched(axis_size, in_batched, f_hats, F, epsilon, step_size):
        f_hats = prepare(axis_size, in_batched, f_hats)
        if in_batched[2] or in_batched[3]:
            return swept(in_batched, f_hats, F, epsilon, step_size)
        how = layout
        if how == "auto":
            how = "map" if isinstance(F, VisitCounts) else "fold_inner"
        if any(jax.tree.leaves(in_batched[1])) or how == "map":
            return looped(multi, in_batched, axis_size, f_hats, F, epsilon, step_size)
        if how == "fold":  # and call ``multi`` again, so outer vmaps fold too
            return folded(multi, axis_size, f_hats, F, epsilon, step_size)
        return folded(group, axis_size, f_hats, F, epsilon, step_size)

    @group.def_vmap
    def group_batched(axis_size, in_batched, f_hats, F, epsilon, step_size):
        f_hats = prepare(axis_size, in_batched, f_hats)
        if in_batched[2] or in_batched[3]:
            return swept(in_batched, f_hats, F, epsilon, step_size)
        return looped(group, in_batched, axis_size, f_hats, F, epsilon, step_size)

    return multi


def _is_power_of_two(n):
    return (n & (n - 1)) == 0


def _reirl_single(
    f_hat: jax.Array,
    F,
    epsilon: jax.Array,
    step_size: jax.Array,
    n_iters: int,
    max_backtracks: int,
    chunk: int = LADDER_CHUNK,
    tol: float = TOL,
    direction_tol: float = DIRECTION_TOL,
    window: int = WINDOW,
    accelerate: bool = True,
    until_converged: bool = True,
) -> REIRLResult:
    dtype = counts_dtype(F)
    n_features = f_hat.shape[0]
    log_n = jnp.log(jnp.asarray(n_rows(F), dtype))
    n_cand = max_backtracks + 1
    n_chunks = -(-n_cand // chunk)
    ladder = jnp.arange(n_chunks * chunk)
    ts_all = step_size * 0.5 ** jnp.minimum(ladder, max_backtracks).astype(dtype)  # [n_chunks * chunk]
    grad_tol = jnp.asarray(tol, dtype) * jnp.linalg.norm(f_hat)

    eps32 = jnp.finfo(dtype).eps

    def rounding(theta, lse):
        # The float error of evaluating s: near the optimum the true increase drops below it, and without
        # this slack the test fails on rounding alone and every iteration runs the whole ladder.
        return 16.0 * eps32 * (jnp.abs(theta @ f_hat) + jnp.abs(lse) + log_n)

    def direction(theta):
        norm = jnp.linalg.norm(theta)
        return theta / jnp.where(norm > 0, norm, 1.0)

    def prox_step(y, logits_y):
        """The line search from y: (theta+, F theta+, its logsumexp, s(theta+)), t, finite, chunks tried, slack."""
        lse_y = jax.nn.logsumexp(logits_y)
        s_y = y @ f_hat - lse_y + log_n
        grad = f_hat - apply_transpose(F, jnp.exp(logits_y - lse_y), n_features)
        slack = rounding(y, lse_y)

        def try_chunk(state):
            i = state[0]
            js = i * chunk + jnp.arange(chunk)
            ts = jax.lax.dynamic_slice(ts_all, (i * chunk,), (chunk,))
            cand = soft_threshold(y[None, :] + ts[:, None] * grad[None, :], (ts * epsilon)[:, None])
            cand_logits = apply(F, cand)  # [chunk, N]
            cand_lse = jax.nn.logsumexp(cand_logits, axis=-1)
            s_cand = cand @ f_hat - cand_lse + log_n
            d = cand - y[None, :]
            bound = s_y + d @ grad - jnp.sum(d * d, axis=1) / (2.0 * ts) - slack
            finite = jnp.isfinite(s_cand) & jnp.all(jnp.isfinite(cand_logits), axis=1)
            ok = ((s_cand >= bound) & finite) | (js == max_backtracks)
            ok = ok & (js <= max_backtracks)
            pick = jnp.argmax(ok)
            picked = (cand[pick], cand_logits[pick], cand_lse[pick], s_cand[pick])
            return (i + 1, jnp.any(ok), picked, (ts[pick], finite[pick]))

        init = (jnp.int32(0), jnp.bool_(False), (y, logits_y, lse_y, s_y), (step_size, jnp.bool_(True)))
        n_tried, _, picked, (t, finite) = jax.lax.while_loop(lambda st: ~st[1], try_chunk, init)
        return picked, t, finite, n_tried, slack

    class Carry(NamedTuple):
        it: jax.Array  # iterations done
        theta: jax.Array
        logits: jax.Array  # F theta
        lse: jax.Array  # logsumexp(F theta)
        s: jax.Array  # s(theta)
        theta_prev: jax.Array
        logits_prev: jax.Array
        momentum: jax.Array  # FISTA's t_k (1 = no momentum)
        u_window: jax.Array  # theta / |theta| at the last direction check
        snap: jax.Array  # theta at the last power-of-two iteration count
        snap_prev: jax.Array  # theta at the power of two before it
        t_last: jax.Array
        nonfinite: jax.Array
        chunks: jax.Array
        reason: jax.Array  # -1 while running

    def iteration(c: Carry) -> Carry:
        if accelerate:
            momentum = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * c.momentum * c.momentum))
            beta = (c.momentum - 1.0) / momentum
            y = c.theta + beta * (c.theta - c.theta_prev)
            logits_y = c.logits + beta * (c.logits - c.logits_prev)
        else:
            momentum, y, logits_y = c.momentum, c.theta, c.logits
        picked, t, finite, n_tried, slack = prox_step(y, logits_y)
        # A candidate that overflowed is refused: keep the iterate (and count it).
        theta, logits, lse, s = jax.tree.map(lambda a, b: jnp.where(finite, a, b), picked,
                                             (c.theta, c.logits, c.lse, c.s))
        gmap = jnp.linalg.norm(picked[0] - y) / t
        # Restart where the full dual g = s - eps |theta|_1 went down: momentum would carry on past the maximum.
        went_down = s - epsilon * jnp.sum(jnp.abs(theta)) < c.s - epsilon * jnp.sum(jnp.abs(c.theta))
        restart = went_down | ~finite
        momentum = jnp.where(restart, jnp.ones_like(momentum), momentum)
        it = c.it + 1
        u = direction(theta)
        check = (it % window) == 0
        stalled = check & (c.it >= window) & (jnp.linalg.norm(u - c.u_window) <= direction_tol) & until_converged
        # A step of length t G raises s by at least t G^2 / 2: once that is within the rounding of s, the line
        # search cannot tell progress from noise (float32: G ~ 1e-2 on the grid), so that G also counts as converged,
        # but only where G is small beside |f_hat|: an unbounded dual's G stays at f_hat's distance from the hull
        # while its rounding grows with |theta|, and its ray is for the direction rule to end.
        floor = jnp.where(gmap <= FLOOR_SCOPE * jnp.linalg.norm(f_hat), jnp.sqrt(2.0 * slack / t), 0.0)
        converged = finite & (gmap <= jnp.maximum(grad_tol, floor)) & until_converged
        reason = jnp.where(converged, STOP_GRADIENT, jnp.where(stalled, STOP_DIRECTION,
                                                                jnp.where(it >= n_iters, STOP_CAP, -1)))
        pow2 = _is_power_of_two(it)
        return Carry(
            it, theta, logits, lse, s,
            jnp.where(restart, theta, c.theta), jnp.where(restart, logits, c.logits), momentum,
            jnp.where(check, u, c.u_window),
            jnp.where(pow2, theta, c.snap), jnp.where(pow2, c.snap, c.snap_prev),
            t, c.nonfinite + (~finite).astype(jnp.int32), c.chunks + n_tried, reason.astype(jnp.int32),
        )

    theta0 = jnp.zeros_like(f_hat)
    logits0 = jnp.zeros(n_rows(F), dtype)
    lse0 = jax.nn.logsumexp(logits0)
    carry0 = Carry(jnp.int32(0), theta0, logits0, lse0, theta0 @ f_hat - lse0 + log_n, theta0, logits0,
                   jnp.ones((), dtype), theta0, theta0, theta0, jnp.asarray(step_size, dtype), jnp.int32(0),
                   jnp.int32(0), jnp.int32(-1))
    out = jax.lax.while_loop(lambda c: c.reason < 0, iteration, carry0)
    theta, t_last = out.theta, out.t_last
    grad = smooth_grad(theta, f_hat, F)
    prox = soft_threshold(theta + t_last * grad, t_last * epsilon)
    grad_norm = jnp.linalg.norm(prox - theta) / t_last
    # theta_half: n in [2^j, 2^(j+1)) leaves snap = theta_(2^j) and snap_prev = theta_(2^(j-1)), in (n/4, n/2]; for
    # n = 1 snap_prev is theta_0 (as the fixed-count iterate n // 2 was), so a one-step run is never "stable" by
    # comparing theta with itself.
    half = out.snap_prev
    chunks = out.chunks / jnp.maximum(out.it, 1)
    return REIRLResult(theta, half, grad_norm, t_last, out.nonfinite, chunks.astype(dtype), out.it, out.reason)
