"""Algorithm 1 for ONE repetition over all conditions, methods and sweep points (no repetition axis): the stages
of ``jaxal.core.pipeline``, vmapped over the sweep points, conditions and methods.

Per repetition, what does not depend on the goal or the method is computed once and shared (``shared_inputs``):
the paired samples, REIRL's sampled trajectories with their feature matrix, and the demonstrations and baselines
of every condition. Each sweep point (``sweep_point``, a number of paired samples padded and masked to one shape)
fits the LSCDE and linear maps once (``fit_point``); the condition and method axes are vmapped inside it
(``method_features``, ``reward_stage``, ``evaluate``), so REIRL's matrix-vector products over the shared feature
matrix become matrix-matrix products. The sweep axis is vmapped outside them (``one_repetition``).

Each step is a top-level function of a ``RepetitionSpec`` (what the domain and the settings fix), the domain's
params, the traced values (``config.Hypers``) and arrays, so each can be called and tested alone;
``make_repetition`` binds the spec and returns the repetition the batch maps over its keys (``jaxal.engine.batch``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxal import rules
from jaxal.config import Hypers, Settings
from jaxal.core import alignment_config, coupling, features, lscde, pipeline, reirl
from jaxal.core import methods as method_table
from jaxal.core.keys import repetition_subkeys
from jaxal.core.pipeline import mean_features
from jaxal.domains.base import Domain
from jaxal.engine import plan


class RepetitionSpec(NamedTuple):
    """What the domain and the settings fix for every repetition (Python values: they shape the program)."""

    domain: Domain
    s: Settings
    methods: tuple[str, ...]  # experiment.methods
    feats: features.Features
    n_conditions: int
    sweep: tuple[int, ...]  # plan.sweep_values
    n_max: int  # the largest sweep point: the paired samples are drawn once at this size
    n_kernels: int
    lscde_static: lscde.LSCDEStatic
    reirl_static: reirl.REIRLStatic
    bandwidth: str  # lscde.bandwidth
    expectation: str  # mapping.expectation
    per_dim: bool  # the per-dimension search runs where a method uses it
    solvers: tuple[str, ...]  # irl.solvers
    # The coupling of unpaired samples, only where a method couples (``plan.coupled``; docs/alignment.md):
    points: tuple[tuple[int, int], ...] = ()  # plan.sweep_points: (n_paired, n_unpaired) per sweep point
    n_unpaired_max: int = 0  # the unpaired samples are drawn once per space at this size
    coupling_static: coupling.CouplingStatic | None = None  # None: nothing couples
    top_k: int = 1  # alignment.top_k


def repetition_spec(domain: Domain, s: Settings) -> RepetitionSpec:
    """The spec of ``domain`` under ``s``; a ConfigError for a solver the domain cannot run."""
    methods = s.experiment.methods
    sweep = plan.sweep_values(s)
    n_max = max(sweep)
    lscde_static = rules.static_part(s.lscde, fold_size=lscde.fold_size(n_max, s.lscde.n_folds))
    reirl_static = rules.static_part(s.reirl)
    bandwidth = s.lscde.bandwidth
    plan.check_solvers(domain, s)
    plan.check_coupling(domain, s)
    points = plan.sweep_points(s)
    coupled = plan.coupled(s)
    return RepetitionSpec(
        domain=domain, s=s, methods=methods, feats=features.Features.of(domain.feature_kind, domain.feature_map),
        n_conditions=len(domain.condition_labels), sweep=sweep, n_max=n_max,
        n_kernels=min(s.lscde.n_kernels, n_max), lscde_static=lscde_static, reirl_static=reirl_static,
        bandwidth=bandwidth, expectation=s.mapping.expectation,
        per_dim=bandwidth == "per_dim" or method_table.uses(methods, bandwidth="per_dim"), solvers=s.irl.solvers,
        points=points, n_unpaired_max=max(m for _, m in points),
        coupling_static=alignment_config.coupling_static(s.alignment) if coupled else None, top_k=s.alignment.top_k,
    )


def discount(dyn: Hypers) -> jax.Array:
    """The run's discount gamma (``reirl.gamma``, traced), which the features, eq. 7 and line 6 share."""
    assert dyn.reirl.gamma is not None  # config.hypers always sets it
    return dyn.reirl.gamma


class SharedInputs(NamedTuple):
    """What a repetition's sweep points, conditions and methods share."""

    x: jax.Array  # [n_max, Dx] paired expert samples
    y: jax.Array  # [n_max, Dy] their agent-space partners
    F: Any  # REIRL's sampled trajectories' features (the domain's trajectory_features)
    k_centres: jax.Array  # the key of LSCDE's kernel centres
    conditions: jax.Array  # [C] condition indices
    x_demos: jax.Array  # [C, ...] the expert demonstrations per condition
    f_opt: jax.Array | None  # [C, K] the Optimal baseline's feature expectation (None where it is not run)
    f_rand: jax.Array | None  # [C, K] the Random baseline's
    x_u: jax.Array | None = None  # [m_max, Dx] unpaired expert samples (None where nothing couples)
    y_u: jax.Array | None = None  # [m_max, Dy] unpaired agent samples


def baseline(spec: RepetitionSpec, params, dyn: Hypers, key: jax.Array, c, kind: str, n_psi: int):
    """An agent-space baseline's feature expectation [K] for condition ``c`` (``kind``: optimal | random);
    None for a baseline that is not run, so a domain need not offer the others."""
    if not method_table.uses(spec.methods, baseline=kind):
        return None
    obs = spec.domain.agent_demos(params, key, c, kind)
    return mean_features(spec.domain.trajectory_features(params, obs, discount(dyn)), n_psi)


def demonstrations(spec: RepetitionSpec, params, dyn: Hypers, k_demos, k_opt, k_rand, n_psi: int, c):
    """Condition ``c``'s expert demonstrations and its baselines' feature expectations. The same keys for every
    condition: the start states are paired across goals."""
    x_demo = spec.domain.expert_demos(params, k_demos, c)
    return x_demo, baseline(spec, params, dyn, k_opt, c, "optimal", n_psi), baseline(spec, params, dyn, k_rand, c,
                                                                                     "random", n_psi)


def shared_inputs(spec: RepetitionSpec, params, dyn: Hypers, key: jax.Array) -> SharedInputs:
    """The repetition's paired samples, REIRL's sample features and every condition's demonstrations, from its
    key (``jaxal.core.keys.repetition_subkeys``)."""
    k_pairs, k_centres, k_samples, k_demos, k_base = repetition_subkeys(key)
    x, y = spec.domain.paired_samples(params, k_pairs, spec.n_max)
    F = spec.domain.trajectory_features(params, spec.domain.reirl_samples(params, k_samples), discount(dyn))
    conditions = jnp.arange(spec.n_conditions)
    k_opt, k_rand = jax.random.split(k_base)
    n_psi = features.n_features(spec.feats.kind, spec.feats.fmap, y.shape[-1])
    demos = functools.partial(demonstrations, spec, params, dyn, k_demos, k_opt, k_rand, n_psi)
    x_demos, f_opt, f_rand = jax.vmap(demos)(conditions)
    if spec.coupling_static is None:
        return SharedInputs(x, y, F, k_centres, conditions, x_demos, f_opt, f_rand)
    assert spec.domain.unpaired_samples is not None  # repetition_spec refused a coupling without them
    k_x, k_y = (jax.random.fold_in(key, tag) for tag in coupling.UNPAIRED_TAGS)
    # At least one row, so that a sweep whose points all have 0 unpaired samples keeps its shapes (weight 0).
    x_u, y_u = spec.domain.unpaired_samples(params, k_x, k_y, max(spec.n_unpaired_max, 1))
    return SharedInputs(x, y, F, k_centres, conditions, x_demos, f_opt, f_rand, x_u, y_u)


def fit_point(spec: RepetitionSpec, dyn: Hypers, x, y, k_centres, n_c) -> tuple[pipeline.Mappings, jax.Array]:
    """Line 3 at one sweep point: the mappings of the first ``n_c`` paired samples (the rest masked), and the
    kernel mask of the chosen centres."""
    weight = (jnp.arange(spec.n_max) < n_c).astype(x.dtype)
    # Folds by index (lscde.fit_data): a prefix of the samples keeps its folds, so the sweep's folds are nested
    # like its samples.
    maps = pipeline.fit_mappings(k_centres, x, y, weight, dyn.lscde, spec.lscde_static, per_dim=spec.per_dim)
    return maps, maps.shared.model.kernel_mask


def point_weights(spec: RepetitionSpec, shared: SharedInputs, n_c, n_u) -> tuple[jax.Array, jax.Array]:
    """The weights (1 valid / 0 padding) of the paired [n_max] and unpaired [m_max] samples at a sweep point."""
    assert shared.x_u is not None
    return ((jnp.arange(spec.n_max) < n_c).astype(shared.x.dtype),
            (jnp.arange(shared.x_u.shape[0]) < n_u).astype(shared.x.dtype))


def couple_point(spec: RepetitionSpec, dyn: Hypers, shared: SharedInputs, n_c, n_u) -> coupling.Coupling:
    """The coupling of the first ``n_u`` unpaired samples of each space with the first ``n_c`` paired ones as
    anchors (``pipeline.couple_samples``; docs/alignment.md)."""
    assert spec.coupling_static is not None and shared.x_u is not None and shared.y_u is not None
    pair_w, u_w = point_weights(spec, shared, n_c, n_u)
    return pipeline.couple_samples(shared.x, shared.y, pair_w, shared.x_u, shared.y_u, u_w, u_w, dyn.alignment,
                                   spec.coupling_static, standardize=spec.lscde_static.standardize)


def fit_coupled(spec: RepetitionSpec, dyn: Hypers, shared: SharedInputs, n_c, n_u, plan: jax.Array
                ) -> pipeline.Mappings:
    """Line 3 of a coupled method at one sweep point (docs/alignment.md; ``pipeline.fit_on_coupling``): the LSCDE
    mapping of the first ``n_c`` paired samples plus the ``top_k`` weighted pairs per unpaired expert sample of
    the point's coupling ``plan`` [m_max, m_max] (``couple_point``)."""
    assert shared.x_u is not None and shared.y_u is not None
    pair_w, _ = point_weights(spec, shared, n_c, n_u)
    return pipeline.fit_on_coupling(shared.k_centres, shared.x, shared.y, pair_w, shared.x_u, shared.y_u, plan,
                                    dyn.lscde, spec.lscde_static, top_k=spec.top_k)


def method_features(spec: RepetitionSpec, dyn: Hypers, maps: pipeline.Mappings, x_demo, f_opt_c, f_rand_c,
                    maps_ot: pipeline.Mappings | None = None):
    """Line 4 for one condition: every method's f_hat [M, K] and LSCDE fallback flag [M] (a coupled method maps
    through ``maps_ot``, ``coupled_mappings``')."""
    base = pipeline.Baselines(f_opt_c, f_rand_c)
    rows = [pipeline.method_feature_expectation(
        m, maps_ot if method_table.TABLE[m].coupled and maps_ot is not None else maps, spec.feats, x_demo,
        discount(dyn), base, spec.expectation, spec.bandwidth) for m in spec.methods]
    return jnp.stack([f for f, _ in rows]), jnp.stack([fb for _, fb in rows])


def reward_stage(spec: RepetitionSpec, params, dyn: Hypers, solver: str, f_hat, F):
    """Line 5 with one estimator (``solver``: reirl | mce) on every f_hat [C, M, K]: its result [C, M, ...]."""
    if solver == "reirl":
        def solve(f):
            return pipeline.estimate_reward(f, F, dyn.reirl, spec.reirl_static)
    else:
        tabular_model = spec.domain.tabular_model
        assert tabular_model is not None  # repetition_spec refused MCE for a domain without one
        model, horizon = tabular_model(params)
        mce_hyper = dyn.irl._replace(epsilon=dyn.reirl.epsilon,
                                     learning_rate=jnp.asarray(dyn.irl.learning_rate, f_hat.dtype))
        mce_static = rules.static_part(spec.s.irl, horizon=horizon)

        def solve(f):
            return pipeline.estimate_reward_mce(f, model, discount(dyn), mce_hyper, mce_static)
    # Conditions innermost: REIRL's batching rule folds that axis into one loop (a method's conditions
    # stop at similar iterations) and loops over the methods (reirl.batch_layout, docs/design.md 3.3).
    return jax.vmap(jax.vmap(solve), in_axes=1, out_axes=1)(f_hat)


def stack_rows(xs: list):
    """The estimators' rows stacked along the method axis (``plan.row_labels``); with one estimator nothing is
    stacked, so REIRL alone is the program it always was."""
    return xs[0] if len(xs) == 1 else jnp.concatenate(xs, axis=1)


def evaluate(spec: RepetitionSpec, params, dyn: Hypers, conditions, theta, theta_half) -> dict:
    """Line 6 and the metrics (the domain's ``evaluate``) for every condition [C] and row [M]."""

    def one(c, theta, theta_half):
        return spec.domain.evaluate(params, c, theta, theta_half, discount(dyn))

    per_method = jax.vmap(one, in_axes=(None, 0, 0))
    return jax.vmap(per_method)(conditions, theta, theta_half)


def sweep_point(spec: RepetitionSpec, params, dyn: Hypers, shared: SharedInputs, n_c) -> tuple[dict, dict, Any]:
    """Lines 3-6 at one sweep point of ``n_c`` paired samples: (the metrics [C, M], the LSCDE diagnostics, theta
    [C, M, K])."""
    maps, kernel_mask = fit_point(spec, dyn, shared.x, shared.y, shared.k_centres, n_c)
    return point_stages(spec, params, dyn, shared, maps, kernel_mask)


def point_stages(spec: RepetitionSpec, params, dyn: Hypers, shared: SharedInputs, maps: pipeline.Mappings,
                 kernel_mask, maps_ot: pipeline.Mappings | None = None, coupling_fit: dict | None = None
                 ) -> tuple[dict, dict, Any]:
    """Lines 4-6 at one sweep point from its mappings (a coupled method's are ``maps_ot``, with the coupling's
    diagnostics ``coupling_fit``): (the metrics [C, M], the fit diagnostics, theta [C, M, K])."""
    per_condition = functools.partial(method_features, spec, dyn, maps, maps_ot=maps_ot)
    f_hat, fallbacks = jax.vmap(per_condition)(shared.x_demos, shared.f_opt, shared.f_rand)  # [C, M, K], [C, M]

    # Each estimator on the same f_hat [C, M, K]; their rows are stacked along the method axis.
    results = [reward_stage(spec, params, dyn, solver, f_hat, shared.F) for solver in spec.solvers]
    theta = stack_rows([r.theta for r in results])
    theta_half = stack_rows([r.theta_half for r in results])
    stage = jax.tree.map(lambda *xs: stack_rows(list(xs)), *[pipeline.reward_diagnostics(r) for r in results])

    out = evaluate(spec, params, dyn, shared.conditions, theta, theta_half)
    out.update(lscde_fallbacks=stack_rows([fallbacks] * len(spec.solvers)), **stage)
    return out, {**pipeline.fit_diagnostics(maps, kernel_mask), **(coupling_fit or {})}, theta


def coupled_mappings(spec: RepetitionSpec, dyn: Hypers, shared: SharedInputs, n_c, n_u
                     ) -> tuple[pipeline.Mappings, dict]:
    """Every sweep point's coupled mapping [n_sweep, ...] and coupling diagnostics.

    Only the points with unpaired samples couple (which they are is static: ``spec.points``), and their couplings
    run one after another (``lax.map``): GW's outer loop and its Sinkhorn solves are while loops, which vmapped
    run every point for as many iterations as the slowest (measured 3-6 times slower on the extended Table III).
    A point without unpaired samples has a zero plan: its coupled pairs all weigh 0, so its fit is Proposed's
    (the same pairs, folds and centres), converged with 0 iterations. The LSCDE fits are vmapped over all points.
    """
    assert shared.x_u is not None and shared.y_u is not None
    coupled = [i for i, (_, m) in enumerate(spec.points) if m > 0]
    n_points = len(spec.points)
    plans = jnp.zeros((n_points, shared.x_u.shape[0], shared.y_u.shape[0]), shared.x.dtype)
    converged = jnp.ones(n_points, bool)
    iters = jnp.zeros(n_points, jnp.int32)
    if coupled:
        idx = jnp.asarray(coupled, jnp.int32)
        cps = jax.lax.map(lambda cu: couple_point(spec, dyn, shared, cu[0], cu[1]), (n_c[idx], n_u[idx]))
        plans = plans.at[idx].set(cps.plan.astype(plans.dtype))
        converged = converged.at[idx].set(cps.converged)
        iters = iters.at[idx].set(cps.n_iters)
    fit = functools.partial(fit_coupled, spec, dyn, shared)
    maps_ot = jax.vmap(lambda c, u, plan: fit(c, u, plan))(n_c, n_u, plans)
    return maps_ot, {"coupling_converged": converged, "coupling_iters": iters}


def one_repetition(spec: RepetitionSpec, params, dyn: Hypers, key: jax.Array) -> tuple[dict, dict, Any]:
    """Algorithm 1 for the repetition of ``key``, every sweep point vmapped: (metrics [n_sweep, C, M],
    diagnostics [n_sweep, ...], theta [n_sweep, C, M, K])."""
    shared = shared_inputs(spec, params, dyn, key)
    if spec.coupling_static is None:
        return jax.vmap(functools.partial(sweep_point, spec, params, dyn, shared))(jnp.asarray(spec.sweep, jnp.int32))
    n_c, n_u = (jnp.asarray(v, jnp.int32) for v in zip(*spec.points, strict=True))
    maps, kernel_mask = jax.vmap(lambda c: fit_point(spec, dyn, shared.x, shared.y, shared.k_centres, c))(n_c)
    maps_ot, coupling_fit = coupled_mappings(spec, dyn, shared, n_c, n_u)
    stages = functools.partial(point_stages, spec, params, dyn, shared)
    return jax.vmap(stages)(maps, kernel_mask, maps_ot, coupling_fit)


def make_repetition(domain: Domain, s: Settings) -> Callable[[Any, Hypers, jax.Array], tuple[dict, dict, Any]]:
    """``one_repetition`` for ``domain`` under ``s``: a function of (params, dyn, key)."""
    spec = repetition_spec(domain, s)

    def repetition(params, dyn: Hypers, key: jax.Array) -> tuple[dict, dict, Any]:
        return one_repetition(spec, params, dyn, key)

    return repetition
