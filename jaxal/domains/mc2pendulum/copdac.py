"""Forward RL of the pendulum: COPDAC-Q on every estimated reward, a host stage after the engine's batch.

The engine's batch (``jaxal.engine.batch.run_batch``, run by ``jaxal.runner``) computes per trial the
corresponding points, the LSCDE and linear maps, the mapped feature expectation of the demonstrations and REIRL, for
every method in one jitted call vmapped over the trials. ``forward_rl`` then runs COPDAC-Q (``jaxal.core.dpg``) on
each estimated reward, vmapped over [methods x trials] and in jitted chunks of episodes, compiled and run by the
engine's chunk runner (``jaxal.engine.chunks``, the batch's too) with the learning carry threaded through the
chunks and a progress line after each, and returns the per-trial metrics in the batch's layout
(docs/mc2pendulum.md).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.config import Settings
from jaxal.core import dpg, metrics
from jaxal.core.keys import repetition_keys
from jaxal.domains.base import Domain, ForwardRLResult
from jaxal.domains.mc2pendulum.config import METHOD_LABELS
from jaxal.domains.mc2pendulum.lattices import MC2PendulumParams, n_dpg_features, normalise_reward
from jaxal.domains.mc2pendulum.pairs import redraw_pairs
from jaxal.domains.mc2pendulum.task import PENDULUM_TASK, PendulumTaskParams, eval_start_angles
from jaxal.engine import chunks

DPG_STREAM = 0xD96  # fold_in constant: DPG's keys per trial, independent of the engine's repetition sub-keys

# vmap axes of a batch of DPG carries: weights and reward per run, hyperparameters and physics shared.
CARRY_AXES = dpg.DPGCarry(
    weights=0, hyper=None,
    task_params=PendulumTaskParams(domain=None, reward_theta=0, reward_offset=0, start_phi=None),
)


@functools.cache
def dpg_chunk_fn(static: dpg.DPGStatic):
    """jit(vmap) of a scan over episodes: (carries [B], keys [B, n]) -> (carries, steps [B, n] int32).

    Each episode has its own key (split once from the trial's key), so the numbers do not depend on the
    chunk size. Module-level and cached, so multirun jobs in one process reuse the compiled executable.
    """

    def one(carry, keys):
        return jax.lax.scan(lambda c, k: dpg.episode(PENDULUM_TASK, static, c, k), carry, keys)

    return jax.jit(jax.vmap(one, in_axes=(CARRY_AXES, 0), out_axes=(CARRY_AXES, 0)))


@functools.cache
def greedy_fn(static: dpg.DPGStatic):
    """jit(vmap) of the deterministic policy's episode: carries [B] -> GreedyEpisode of [B]."""
    key = jax.random.key(0)  # unused by the pendulum's deterministic start
    return jax.jit(jax.vmap(lambda c: dpg.greedy_episode_length(PENDULUM_TASK, static, c, key),
                            in_axes=(CARRY_AXES,)))


@functools.cache
def greedy_starts_fn(static: dpg.DPGStatic):
    """jit(vmap) of the deterministic policy's episodes from given starts: (carries [B], phis [S]) ->
    GreedyEpisode of [B, S]."""
    key = jax.random.key(0)

    def from_starts(carry, phis):
        def one(phi):
            c = carry._replace(task_params=carry.task_params._replace(start_phi=phi))
            return dpg.greedy_episode_length(PENDULUM_TASK, static, c, key)

        return jax.vmap(one)(phis)

    return jax.jit(jax.vmap(from_starts, in_axes=(CARRY_AXES, None)))


def first_below(moving_avg: np.ndarray, threshold: float, window: int) -> np.ndarray:
    """First episode (1-based) whose full-window moving average is below ``threshold`` [...]; NaN if none.

    Episodes before the first full window are skipped (their average covers fewer episodes).
    """
    below = moving_avg < threshold
    below[..., : window - 1] = False
    first = np.argmax(below, axis=-1).astype(np.float64) + 1.0
    return np.where(np.any(below, axis=-1), first, np.nan)


class DPGOutcome(NamedTuple):
    """Host-side results of phase 2, shaped [M, R, ...]."""

    steps: np.ndarray  # [M, R, E] int: steps of every learning episode (behaviour policy)
    greedy_steps: np.ndarray  # [M, R] int: the final deterministic policy's steps
    greedy_reached: np.ndarray  # [M, R] bool
    starts_reached: np.ndarray  # [M, R, S] bool: the final deterministic policy from each start angle at rest
    greedy_by_chunk: np.ndarray  # [M, R, n_chunks] int: the deterministic policy's steps after each chunk
    episodes_by_chunk: np.ndarray  # [n_chunks] int: episodes done at the end of each chunk
    compile_s: float
    run_s: float
    weights: dpg.DPGWeights | None = None  # [M, R, K] each: the final actor and critics (artifacts.npz)


def run_dpg(
    params: MC2PendulumParams, s: Settings, theta: np.ndarray, labels: list[str], stage=print
) -> DPGOutcome:
    """COPDAC-Q on every estimated reward theta [M, R, K] at once, in jitted chunks with progress.

    Trial r uses the same DPG keys under every method (common random numbers, as in phase 1).
    """
    g = s.domain.dpg
    n_methods, n_trials = theta.shape[:2]
    n_runs, n_ep = n_methods * n_trials, g.n_episodes
    dtype = jnp.float64 if s.experiment.x64 else jnp.float32
    static = dpg.DPGStatic(max_steps=g.max_steps, project_actor=g.project_actor)
    hyper = dpg.DPGHyper(*(jnp.asarray(v, dtype) for v in (
        g.sigma_b, g.a_theta, g.a_w, g.a_v, g.gamma, params.pendulum.max_torque)))
    reward_theta, reward_offset = normalise_reward(params, jnp.asarray(theta, dtype).reshape(n_runs, -1),
                                                   g.reward_norm)
    n_feat = n_dpg_features(params)
    zeros = jnp.zeros((n_runs, n_feat), dtype)
    carry = dpg.DPGCarry(dpg.DPGWeights(zeros, zeros, zeros), hyper,
                         PendulumTaskParams(params, reward_theta, reward_offset))
    trial_keys = jax.vmap(lambda k: jax.random.fold_in(k, DPG_STREAM))(
        repetition_keys(s.experiment.seed, n_trials))
    episode_keys = jax.vmap(lambda k: jax.random.split(k, n_ep))(trial_keys)  # [R, E]
    episode_keys = episode_keys[jnp.tile(jnp.arange(n_trials), n_methods)]  # [M * R, E], method-major

    # Episodes in chunks along axis 1 of the keys; the last chunk is shorter rather than padded, so the carry
    # learns from exactly n_ep episodes.
    chunking = chunks.Chunking(n_ep, g.chunk, axis=1, pad=False)
    chunk_fn, greedy = dpg_chunk_fn(static), greedy_fn(static)
    t0 = time.perf_counter()
    compiled = chunks.compile_chunks(lambda k: chunk_fn.lower(carry, k), episode_keys, chunking)
    greedy_c = greedy.lower(carry).compile()
    compile_s = time.perf_counter() - t0

    steps = np.zeros((n_runs, n_ep), np.int32)
    greedy_by_chunk, done_by_chunk = [], []
    t1 = time.perf_counter()

    def after(start: int, done: int, carry: dpg.DPGCarry, st: np.ndarray) -> None:
        steps[:, start:done] = st
        greedy_by_chunk.append(np.asarray(greedy_c(carry).steps))
        done_by_chunk.append(done)
        recent = steps[:, max(0, done - g.window) : done].mean(axis=1).reshape(n_methods, n_trials).mean(axis=1)
        parts = " | ".join(f"{lab} {v:.1f}" for lab, v in zip(labels, recent, strict=True))
        stage(f"DPG episodes {done}/{n_ep} ({time.perf_counter() - t1:.1f} s): moving-average steps "
              f"(last {min(g.window, done)}, mean of {n_trials} trials) {parts}")

    carry, _ = chunks.run_chunks(lambda c, k: compiled[k.shape[1]](c, k), episode_keys, chunking, carry, after)
    final = greedy_c(carry)
    final_steps, reached = np.asarray(final.steps), np.asarray(final.reached)
    phis = jnp.asarray(eval_start_angles(g.eval_starts), dtype)
    starts_reached = np.asarray(greedy_starts_fn(static)(carry, phis).reached)
    run_s = time.perf_counter() - t1
    shape = (n_methods, n_trials)
    return DPGOutcome(
        steps=steps.reshape(shape + (n_ep,)),
        greedy_steps=final_steps.reshape(shape),
        greedy_reached=reached.reshape(shape),
        starts_reached=starts_reached.reshape(shape + (g.eval_starts,)),
        greedy_by_chunk=np.stack(greedy_by_chunk, axis=-1).reshape(shape + (len(done_by_chunk),)),
        episodes_by_chunk=np.asarray(done_by_chunk),
        compile_s=compile_s,
        run_s=run_s,
        weights=dpg.DPGWeights(*(np.asarray(w).reshape(shape + (n_feat,)) for w in carry.weights)),
    )


def dpg_metrics(out: DPGOutcome, s: Settings) -> tuple[dict, np.ndarray]:
    """Per-trial metrics {name: [M, R]} and the moving-average learning curves [M, R, E]."""
    g = s.domain.dpg
    moving = np.asarray(metrics.moving_average(jnp.asarray(out.steps, jnp.float32), g.window), np.float64)
    return {
        "mean_steps": out.steps.mean(axis=-1),
        "first_below_episode": first_below(moving, g.threshold, g.window),
        "success_share": out.greedy_reached.astype(np.float64),
        "final_ma_below": (moving[..., -1] < g.threshold).astype(np.float64),
        "starts_success_share": out.starts_reached.mean(axis=-1),
        "greedy_steps": out.greedy_steps.astype(np.float64),
        "final_moving_average": moving[..., -1],
    }, moving


def forward_rl(res, domain: Domain, s: Settings, stage=print) -> ForwardRLResult:
    """COPDAC-Q on the batch's estimated rewards theta [C=1, M, n_sweep=1, R, K], after the batch.

    Returns the per-trial metrics of ``dpg_metrics`` shaped [1, M, 1, R] (the batch's layout, so the table and
    results.json's ``per_repetition`` hold them beside the batch's own), the success counts for the summary, and
    the domain's results: learning curves, the corresponding points' trajectories, the definitions behind the
    metrics and the stage's timing. ``stage(message)`` prints progress.
    """
    d, g = s.domain, s.domain.dpg
    methods = list(s.experiment.methods)
    labels = [METHOD_LABELS[m] for m in methods]
    n_trials = s.experiment.n_reps
    theta = np.asarray(res.theta[0, :, 0])  # [M, R, K]
    n_runs = len(methods) * n_trials
    stage(f"forward RL: COPDAC-Q, {g.n_episodes} episodes of at most {g.max_steps} steps, "
          f"{len(methods)} mappings x {n_trials} trials = {n_runs} runs vmapped, chunks of {g.chunk}")
    out = run_dpg(domain.params, s, theta, labels, stage=stage)
    stage(f"DPG: compile {out.compile_s:.2f} s, run {out.run_s:.2f} s")
    per_trial, moving = dpg_metrics(out, s)
    pairs = redraw_pairs(domain.params, s, n_trials)

    sd = moving.std(axis=1, ddof=1) if n_trials > 1 else np.zeros_like(moving[:, 0])
    summary = {
        "success": {lab: f"{int(out.greedy_reached[mi].sum())}/{n_trials}" for mi, lab in enumerate(labels)},
        "final_ma_below": {lab: f"{int(per_trial['final_ma_below'][mi].sum())}/{n_trials}"
                           for mi, lab in enumerate(labels)},
        "starts_success_share": {lab: float(per_trial["starts_success_share"][mi].mean())
                                 for mi, lab in enumerate(labels)},
        "pairs_not_reached": int(np.sum(~pairs["agent"].reached) + np.sum(~pairs["expert"].reached)),
    }
    domain_results = {
        "labels": dict(zip(methods, labels, strict=True)),
        "learning_curves": {
            method: {
                "steps": out.steps[mi],
                "moving_average": moving[mi],
                "moving_average_mean": moving[mi].mean(axis=0),
                "moving_average_sd": sd[mi],
                "greedy_steps_by_chunk": out.greedy_by_chunk[mi],
            }
            for mi, method in enumerate(methods)
        },
        "learning_curves_axes": ["repetition", "episode"],
        "episodes_by_chunk": out.episodes_by_chunk,
        "first_below": {"threshold": g.threshold, "window": g.window,
                        "definition": "first episode (1-based, >= window) whose trailing moving average of "
                                      "steps per episode is below threshold; null if never"},
        "pairs": {
            "mode": d.pairs,
            "explore_policy": d.explore_policy,
            "expert_steps": pairs["expert"].last,
            "expert_reached": pairs["expert"].reached,
            "agent_steps": pairs["agent"].last,
            "agent_reached": pairs["agent"].reached,
        },
        "reward_normalisation": g.reward_norm,
        "timing": {"dpg_compile_s": out.compile_s, "dpg_run_s": out.run_s},
    }
    succ = ", ".join(f"{lab} {summary['success'][lab]}" for lab in labels)
    stage(f"final deterministic policy swings up from hanging: {succ}")
    ma = ", ".join(f"{lab} {summary['final_ma_below'][lab]}" for lab in labels)
    stage(f"moving average of the last {g.window} episodes below {g.threshold:g}: {ma}")
    st = ", ".join(f"{lab} {summary['starts_success_share'][lab]:.2f}" for lab in labels)
    stage(f"final deterministic policy's swing-up share from {g.eval_starts} start angles at rest: {st}")
    return ForwardRLResult(
        metrics={k: v[None, :, None] for k, v in per_trial.items()},  # [M, R] -> [C=1, M, n_sweep=1, R]
        summary=summary,
        domain_results=domain_results,
        compile_s=out.compile_s,
        run_s=out.run_s,
        data={"moving": moving, "pairs": pairs},
        # [M, R, K] -> [C=1, M, n_sweep=1, R, K]: the actor mu(s) = theta^T psi(s) and its two critics
        artifacts={f"dpg_{name}": v[None, :, None] for name, v in
                   zip(("actor_theta", "critic_w", "critic_v"), out.weights, strict=True)},
    )
