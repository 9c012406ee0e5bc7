"""Algorithm 1 for ONE repetition, and the batch over every axis in one jitted call (DESIGN 2, "Batch layout").

Per repetition, what does not depend on the goal or the method is computed once and shared: the paired
samples, the LSCDE fit and its cross-validation, the linear map, and REIRL's sampled trajectories with their
feature matrix. The condition and method axes are vmapped inside, so REIRL's matrix-vector products over the
shared feature matrix become matrix-matrix products; the sweep axis (number of paired samples, padded and
masked to one shape) and the repetition axis are vmapped outside. Outputs are shaped
``[n_conditions, n_methods, n_sweep, n_reps, ...]``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.config import Dynamic, Settings
from jaxal.core import features, lscde, mapping, reirl
from jaxal.domains.base import Domain


class BatchResult(NamedTuple):
    """Host-side outputs of ``run_batch`` (NumPy arrays)."""

    metrics: dict  # name -> [C, M, n_sweep, n_reps] per-repetition metrics of the domain and of REIRL
    fit: dict  # name -> [n_sweep, n_reps] LSCDE diagnostics (sigma, lambda, edges)
    theta: np.ndarray  # [C, M, n_sweep, n_reps, K]
    batch_shape: tuple  # (C, M, n_sweep, n_reps)
    compile_s: float
    run_s: float


def sweep_values(s: Settings) -> tuple[int, ...]:
    """Numbers of paired samples swept inside the batch (one value when there is no sweep)."""
    return tuple(s.experiment.sweep.n_paired) if s.experiment.sweep.n_paired else (s.domain.n_paired,)


def repetition_keys(seed: int, n_reps: int) -> jax.Array:
    """Per-repetition keys, reused across conditions, methods and sweep points (common random numbers)."""
    return jax.random.split(jax.random.key(seed), n_reps)


class RepetitionKeys(NamedTuple):
    """The named, never reused keys of one repetition (a domain that redraws, e.g. for a figure, what the
    batch drew uses these)."""

    pairs: jax.Array  # paired samples
    centres: jax.Array  # LSCDE kernel centres
    samples: jax.Array  # REIRL's sampled trajectories
    demos: jax.Array  # expert demonstrations
    baselines: jax.Array  # agent-space demonstrations of the Optimal and Random baselines


def repetition_subkeys(key: jax.Array) -> RepetitionKeys:
    """Split one repetition key into its named keys."""
    return RepetitionKeys(*jax.random.split(key, 5))


def mean_features(F, n_features: int) -> jax.Array:
    """(1/M) sum_m F_m of trajectory features: a dense [M, K] matrix or implicit ``reirl.VisitCounts``."""
    if isinstance(F, reirl.VisitCounts):
        return reirl.mean_counts(F, n_features)
    return jnp.mean(F, axis=0)


def make_repetition(domain: Domain, s: Settings) -> Callable[[Any, Dynamic, jax.Array], dict]:
    """Algorithm 1 for one repetition over all conditions, methods and sweep points (no repetition axis)."""
    methods = s.experiment.methods
    kind, fmap = domain.feature_kind, domain.feature_map
    n_conditions = len(domain.condition_labels)
    sweep = sweep_values(s)
    n_max = max(sweep)
    n_kernels = min(s.lscde.n_kernels, n_max)
    lc, rc = s.lscde, s.reirl

    def one_repetition(params, dyn: Dynamic, key: jax.Array) -> dict:
        k_pairs, k_centres, k_samples, k_demos, k_base = repetition_subkeys(key)
        x, y = domain.paired_samples(params, k_pairs, n_max)
        F = domain.trajectory_features(params, domain.reirl_samples(params, k_samples), dyn.gamma)
        conditions = jnp.arange(n_conditions)
        k_opt, k_rand = jax.random.split(k_base)
        n_psi = features.n_features(kind, fmap, y.shape[-1])

        def baseline(k, c, kind_):
            # Only for the baselines that are run (None otherwise), so a domain need not offer the others.
            if kind_.capitalize() not in methods:
                return None
            obs = domain.agent_demos(params, k, c, kind_)
            return mean_features(domain.trajectory_features(params, obs, dyn.gamma), n_psi)

        def demos(c):
            # The same keys for every condition: the start states are paired across goals.
            x_demo = domain.expert_demos(params, k_demos, c)
            return x_demo, baseline(k_opt, c, "optimal"), baseline(k_rand, c, "random")

        x_demos, f_opt, f_rand = jax.vmap(demos)(conditions)

        def one_sweep_point(n_c):
            weight = (jnp.arange(n_max) < n_c).astype(x.dtype)
            centre_idx, kernel_mask = lscde.choose_centres(k_centres, weight, n_kernels)
            # Paired samples are i.i.d. (or shuffled by the domain), so folds by index are random folds,
            # and a prefix of the samples keeps its folds: the sweep's folds are nested like its samples.
            fold_ids = jnp.arange(n_max) % lc.n_folds
            lmap = mapping.fit_lscde_mapping(
                x,
                y,
                weight,
                fold_ids,
                centre_idx,
                kernel_mask,
                dyn.sigma_grid,
                dyn.lambda_grid,
                lc.n_folds,
                standardize=lc.standardize,
                mask_heldout_centres=lc.cv_mask_heldout_centres,
                score=lc.score,
            )
            linmap = mapping.fit_linear(x, y, weight)

            def method_features(x_demo, f_opt_c, f_rand_c):
                rows, fallbacks = [], []
                for m in methods:
                    fb = jnp.zeros((), jnp.int32)
                    if m in ("Proposed", "Proposed (density)"):
                        mode = s.mapping.expectation if m == "Proposed" else "density"
                        f, fb = mapping.lscde_feature_expectation(kind, fmap, lmap, x_demo, dyn.gamma, mode)
                    elif m == "LinearRegression":
                        f = mapping.linear_feature_expectation(kind, fmap, linmap, x_demo, dyn.gamma)
                    elif m == "Optimal":
                        f = f_opt_c
                    else:
                        f = f_rand_c
                    rows.append(f)
                    fallbacks.append(fb)
                return jnp.stack(rows), jnp.stack(fallbacks)

            f_hat, fallbacks = jax.vmap(method_features)(x_demos, f_opt, f_rand)  # [C, M, K], [C, M]

            def solve(f):
                return reirl.reirl(f, F, dyn.epsilon, dyn.step_size, rc.n_iters, rc.max_backtracks)

            res = jax.vmap(jax.vmap(solve))(f_hat)

            def evaluate(c, theta, theta_half):
                return domain.evaluate(params, c, theta, theta_half, dyn.gamma)

            per_method = jax.vmap(evaluate, in_axes=(None, 0, 0))
            out = jax.vmap(per_method)(conditions, res.theta, res.theta_half)
            out.update(
                lscde_fallbacks=fallbacks,
                reirl_grad_norm=res.grad_norm,
                reirl_theta_norm=jnp.linalg.norm(res.theta, axis=-1),
                reirl_nonfinite_steps=res.nonfinite_steps,
                reirl_step=res.step,
                reirl_ladder_chunks=res.ladder_chunks,
            )
            fit = {
                "sigma": lmap.model.sigma,
                "lambda": lmap.model.lam,
                "sigma_at_edge": lmap.cv.sigma_at_edge,
                "lambda_at_edge": lmap.cv.lambda_at_edge,
                "n_kernels": jnp.sum(kernel_mask).astype(jnp.int32),
                "all_alpha_zero": ~jnp.any(lmap.model.alpha > 0),
            }
            return out, fit, res.theta

        return jax.vmap(one_sweep_point)(jnp.asarray(sweep, jnp.int32))

    return one_repetition


def make_batch(domain: Domain, s: Settings) -> Callable:
    """``jit(vmap(one_repetition))`` over the repetition keys (``lax.map`` in chunks when memory-bound)."""
    one = make_repetition(domain, s)
    max_batch = s.experiment.max_batch

    def batch(params, dyn, keys):
        if max_batch is not None and max_batch < keys.shape[0]:
            return jax.lax.map(lambda k: one(params, dyn, k), keys, batch_size=max_batch)
        return jax.vmap(one, in_axes=(None, None, 0))(params, dyn, keys)

    return jax.jit(batch)


def _to_layout(a: np.ndarray) -> np.ndarray:
    """[R, n_sweep, C, M, ...] -> [C, M, n_sweep, R, ...]."""
    return np.transpose(a, (2, 3, 1, 0) + tuple(range(4, a.ndim)))


def run_batch(domain: Domain, s: Settings, dyn: Dynamic) -> BatchResult:
    """Compile and run the whole experiment as one jitted call; compile and run times are measured apart."""
    keys = repetition_keys(s.experiment.seed, s.experiment.n_reps)
    fn = make_batch(domain, s)
    dyn = jax.tree.map(jnp.asarray, dyn)
    t0 = time.perf_counter()
    compiled = fn.lower(domain.params, dyn, keys).compile()
    t1 = time.perf_counter()
    out, fit, theta = jax.block_until_ready(compiled(domain.params, dyn, keys))
    t2 = time.perf_counter()
    out = {k: _to_layout(np.asarray(v)) for k, v in out.items()}
    fit = {k: np.asarray(v).T for k, v in fit.items()}  # [R, n_sweep] -> [n_sweep, R]
    theta = _to_layout(np.asarray(theta))
    shape = (
        len(domain.condition_labels),
        len(s.experiment.methods),
        len(sweep_values(s)),
        s.experiment.n_reps,
    )
    return BatchResult(out, fit, theta, shape, t1 - t0, t2 - t1)
