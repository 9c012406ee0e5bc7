"""Public Python API: Algorithm 1 of the paper on your own problem, as pure functions of arrays and keys.

Everything here is built from the kernels in ``jaxal.core`` (nothing is re-implemented) and is jit- and
vmap-friendly: every function is a pure function of arrays and PRNG keys, a stage's settings are its config, the
same frozen dataclass the command line fills from its section (``LSCDEConfig`` for ``lscde.*``, ``REIRLConfig``
for ``reirl.*``, ``VIConfig`` for ``vi.*``; checked by the same rules, so a bad value reads the same one-line
``ConfigError``), and results are NamedTuples (pytrees). A config's static fields (sizes, modes) are part of the
compiled program, its traced ones (grids, discount, margin, step) are array arguments: changing them does not
recompile. The public functions are already wrapped in ``jax.jit``, so they compile once per shape and can be
``jax.vmap``-ed over keys or data::

    import jax, jaxal
    feats = jaxal.onehot_features(agent.state_features)
    res = jaxal.apprenticeship(key, (x_pairs, y_pairs), demos_x, agent, feats, reirl=jaxal.REIRLConfig(n_iters=500))
    res.goal, res.policy                              # argmax of R_hat, greedy policy for R_hat
    many = jax.vmap(lambda k: jaxal.apprenticeship(k, (x_pairs, y_pairs), demos_x, agent, feats))(keys)

The pieces, in the order of Algorithm 1 (paper sec. III):

* ``fit_mapping``: LSCDE p(y|x) from paired samples with cross-validated (sigma, lambda) (eq. 3-5);
  the returned ``LSCDEMap`` gives ``conditional_mean`` (eq. 7 before averaging), ``density`` (p(y|x), eq. 6's
  integrand) and ``feature_expectation`` (eq. 7, generalised to reward features psi);
* ``fit_coupled_mapping``: beyond the paper, the same fit on the paired samples plus the weighted pairs of an
  optimal-transport coupling of unpaired samples of each space (``AlignmentConfig``, the command line's
  ``alignment.*``; docs/alignment.md), with the coupling's convergence; ``apprenticeship(unpaired=...)`` uses it;
* ``reirl``: relative-entropy IRL on a feature expectation and sampled trajectories' features;
* ``value_iteration`` / ``solve``: forward RL on a tabular MDP (deterministic, or stochastic: ``tabular_mdp``
  with outcome probabilities, e.g. a gymnasium environment read by ``jaxal.from_gymnasium``);
* ``apprenticeship``: all of it end to end.

Every function checks its arguments' shapes and dtypes first (``jaxal.api_checks``; static under jit) and raises
one ``ValueError`` naming the argument, the shape it needs and the shape it got; a config's values are checked by
its fields' rules (``jaxal.rules``), a traced value given as an array (e.g. under ``jax.vmap``) by its shape.

Documentation with a worked example: ``docs/api.md``; a complete new domain: ``examples/custom_domain.py``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import api_checks as _checks
from jaxal import rules as _rules
from jaxal.core import alignment_config as _alignment_config
from jaxal.core import coupling as _coupling
from jaxal.core import defaults as _defaults
from jaxal.core import features as _features
from jaxal.core import mapping as _mapping
from jaxal.core import mdp as _mdp
from jaxal.core import methods as _methods
from jaxal.core import pipeline as _pipeline
from jaxal.core import reirl as _reirl
from jaxal.core import tabular as _tabular
from jaxal.core.alignment_config import AlignmentConfig
from jaxal.core.lscde_config import LSCDEConfig
from jaxal.core.reirl_config import REIRLConfig
from jaxal.core.vi_config import VIConfig
from jaxal.errors import ConfigError

__all__ = [
    "DEFAULT_LAMBDA_GRID",
    "DEFAULT_SIGMA_GRID",
    "AlignmentConfig",
    "ApprenticeshipResult",
    "CoupledMapping",
    "Coupling",
    "Features",
    "LSCDEConfig",
    "LSCDEMap",
    "LinearMap",
    "MDPSolution",
    "REIRLConfig",
    "REIRLResult",
    "TabularMDP",
    "VIConfig",
    "VisitCounts",
    "apprenticeship",
    "fit_coupled_mapping",
    "fit_linear_mapping",
    "fit_mapping",
    "grid_mdp",
    "identity_features",
    "onehot_features",
    "rbf_features",
    "reirl",
    "sample_trajectories",
    "solve",
    "tabular_mdp",
    "trajectory_features",
    "value_iteration",
]

# The paper's cross-validation grids (docs/design.md 3.1), in the units the fit works in: the engine's defaults.
DEFAULT_SIGMA_GRID = _defaults.SIGMA_GRID
DEFAULT_LAMBDA_GRID = _defaults.LAMBDA_GRID

# The engine's own types (the API adds no parallel ones).
Features = _features.Features  # reward features psi: kind (static), centres, width; .psi, .n_features
LSCDEMap = _mapping.LSCDEMapping  # fit_mapping's result: .conditional_mean, .density, .feature_expectation, ...
LinearMap = _mapping.LinearMapping  # fit_linear_mapping's result: .conditional_mean, .feature_expectation
REIRLResult = _reirl.REIRLResult
Coupling = _coupling.Coupling  # a coupling of unpaired samples: plan, converged, n_iters, cost, gw_cost
from jaxal.core.reirl import VisitCounts  # noqa: E402  (re-exported beside the API's own types)

_float = _features.as_float

# A config is a pytree: its traced fields are the leaves (jit traces them), its static fields the structure (part of
# the compiled program), as rejax marks ``pytree_node``.
for _cls in (LSCDEConfig, REIRLConfig, VIConfig, AlignmentConfig):
    jax.tree_util.register_dataclass(
        _cls, data_fields=list(_rules.traced_names(_cls)),
        meta_fields=[f.name for f in dataclasses.fields(_cls) if f.name not in _rules.traced_names(_cls)])
_LSCDE, _REIRL, _VI = LSCDEConfig(), REIRLConfig(), VIConfig()  # the defaults (the command line's)
_ALIGNMENT = AlignmentConfig()  # kind none, as on the command line: a coupled fit names its kind


def _is_array(value) -> bool:
    return isinstance(value, jax.Array | np.ndarray | np.generic)


def _check_config(config, cls, section: str):
    """A stage's config, checked as the command line checks its section (``rules.check_fields``: the same
    ConfigError); a traced field given as an array (traced or batched by the caller) is checked by its shape."""
    _checks.instance(section, config, cls, f"a jaxal.{cls.__name__} (the {section}.* settings)")
    arrays = {}
    for name in _rules.traced_names(cls):
        value = getattr(config, name)
        if _is_array(value):
            arrays[name] = getattr(cls, name)
            if isinstance(arrays[name], tuple):
                _checks.Dims().array(f"{section}.{name}", value, (name.split("_")[0] + "s",),
                                     hint="a 1-D grid of candidates")
            else:
                _checks.scalar(f"{section}.{name}", value)
    plain = dataclasses.replace(config, **arrays)
    _rules.check_types(plain, section)
    _rules.check_fields(plain, section)


def _check_folds(config: LSCDEConfig, n: int) -> None:
    """The command line's rule for ``lscde.n_folds`` (``config.validate_common``): at most the paired samples."""
    if config.n_folds > n:
        raise ConfigError("lscde.n_folds", config.n_folds, f"at most the number of paired samples ({n})")


def _public(check, static_argnames=(), after=None, prepare=None):
    """``jax.jit`` with ``check`` run on the bound arguments first, outside the trace: a wrong type (a string, a
    bare array for a tuple) fails there with the check's one line instead of inside jit's argument handling, and
    under a caller's jit or vmap the shapes it reads are static. ``prepare(arguments)`` may then replace arguments
    the call does not read (so they do not recompile it); ``after(result, **arguments)`` runs on the result (e.g.
    a warning that needs its concrete values). The wrapper keeps the jitted function's ``_cache_size`` and
    ``lower``."""

    def wrap(fn):
        signature = inspect.signature(fn)
        jitted = jax.jit(fn, static_argnames=static_argnames)

        @functools.wraps(fn)
        def public(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            check(**bound.arguments)
            if prepare is None:
                out = jitted(*args, **kwargs)
            else:
                prepare(bound.arguments)
                out = jitted(*bound.args, **bound.kwargs)
            if after is not None:
                after(out, **bound.arguments)
            return out

        public._cache_size = jitted._cache_size
        public.lower = jitted.lower
        return public

    return wrap


# ---------------------------------------------------------------------------------------------------------
# Reward features psi(y)


def onehot_features(state_features: jax.Array) -> Features:
    """One-hot reward features over a finite set of agent states (the default of both tabular domains).

    Args:
      state_features: [S, dy] the agent features y(s) of every state; psi(y) is the indicator of the state
        whose features are nearest to y.
    Returns:
      ``Features`` with K = S.
    """
    _checks.Dims().array("state_features", state_features, ("S", "dy"))
    centres = _float(state_features)
    return Features("onehot", centres, jnp.ones((), centres.dtype))


def rbf_features(centres: jax.Array, width) -> Features:
    """Gaussian bumps psi_k(y) = exp(-|y - c_k|^2 / 2 s^2) (the pendulum's default).

    Args:
      centres: [K, dy] bump centres c_k (e.g. a lattice over the agent space).
      width: [] or [dy] the width s.
    Returns:
      ``Features`` with K = centres.shape[0].
    """
    dims = _checks.Dims()
    dims.array("centres", centres, ("K", "dy"))
    if np.ndim(width) == 0:
        _checks.scalar("width", width)
    else:
        dims.array("width", width, ("dy",), hint="one width, or one per agent dimension")
    centres = _float(centres)
    return Features("rbf", centres, _float(width))


def identity_features(dy: int) -> Features:
    """psi(y) = y (a reward linear in the agent features; it can only peak at a border of the space).

    Args:
      dy: the dimension of the agent features.
    Returns:
      ``Features`` with K = dy.
    """
    if isinstance(dy, bool) or not isinstance(dy, int | np.integer) or dy < 1:
        raise ValueError(f"dy: expected an integer >= 1 (the agent features' dimension), got {dy!r}")
    return Features("identity", jnp.zeros((0, dy), jnp.result_type(float)), jnp.ones((), jnp.result_type(float)))


# ---------------------------------------------------------------------------------------------------------
# Mappings: LSCDE (the proposed method) and linear regression (the sec. IV-C baseline)


def _check_fit_mapping(x_pairs, y_pairs, key, config, sample_weight, **_) -> None:
    """``fit_mapping``'s arguments, checked before it is traced."""
    _check_config(config, LSCDEConfig, "lscde")
    _checks.key("key", key)
    dims = _check_pairs(x_pairs, y_pairs, sample_weight)
    _check_folds(config, dims.sizes["n"][0])


@_public(_check_fit_mapping, static_argnames=("shuffle_folds",))
def fit_mapping(
    x_pairs: jax.Array,
    y_pairs: jax.Array,
    *,
    key: jax.Array,
    config: LSCDEConfig = _LSCDE,
    sample_weight=None,
    shuffle_folds: bool = True,
) -> LSCDEMap:
    """Fit LSCDE p(y|x) on paired samples, with (sigma, lambda) chosen by K-fold cross-validation (eq. 3-5).

    Algorithm 1, line 3 (Sugiyama et al. 2010; docs/design.md 3.1). b = min(config.n_kernels, n) kernel centres
    are drawn uniformly without replacement from the paired samples with ``key``; the whole folds x sigma x lambda
    grid is one vmapped computation, then the model is refitted on all samples at the best point.

    Args:
      x_pairs: [n, dx] expert features of the paired samples (x^c_i).
      y_pairs: [n, dy] the corresponding agent features (y^c_i).
      key: PRNG key (kernel centres; fold assignment when ``shuffle_folds``).
      config: the fit's settings, the command line's ``lscde.*`` (``LSCDEConfig``: n_kernels, n_folds (at most
        n), sigma_grid, lambda_grid, standardize, score, cv_mask_heldout_centres, bandwidth, per_dim_passes,
        per_dim_step, per_dim_tol, per_dim_scale_range; docs/reference.md). ``bandwidth="per_dim"``: a width per
        expert and agent dimension, sigma_d = s_d sigma*, and lambda chosen by a compass search on the same
        cross-validation score from the shared optimum (``jaxal.core.lscde.refine_per_dim``); ``model.sigma`` is
        then [dx + dy] (expert dimensions first) and ``per_dim`` records the scales and which dimensions are off
        (a width of at least 100 sd of the samples on its dimension).
      sample_weight: [n] optional 1/0 weights (0 = padding, never used), e.g. to share one shape across sets.
      shuffle_folds: static; random balanced folds (True), or folds by index i mod n_folds (the experiment
        engine's choice for i.i.d. samples). Use True when the samples are ordered (e.g. along trajectories).
    Returns:
      ``LSCDEMap``.
    """
    return _fit_mapping(x_pairs, y_pairs, key, config, sample_weight, shuffle_folds)


def _fit_mapping(x_pairs, y_pairs, key, config: LSCDEConfig, sample_weight, shuffle_folds: bool) -> LSCDEMap:
    static, hyper = _rules.split(config, convert=_float)
    weight = None if sample_weight is None else _float(sample_weight)
    maps = _pipeline.fit_mappings(key, _float(x_pairs), _float(y_pairs), weight, hyper, static, linear=False,
                                  per_dim=static.bandwidth == "per_dim", shuffle_folds=shuffle_folds)
    return _pipeline.proposed_mapping(maps, static.bandwidth)


class CoupledMapping(NamedTuple):
    """``fit_coupled_mapping``'s result: the mapping and the coupling it was fitted on."""

    mapping: LSCDEMap  # LSCDE on the paired samples plus the coupling's weighted pairs
    coupling: Coupling  # the plan [m_x, m_y] and its convergence (``converged``, ``n_iters``): check it


def _check_unpaired(unpaired, alignment, x_pairs, y_pairs, lscde: LSCDEConfig) -> None:
    """Unpaired samples (x_u [m_x, dx], y_u [m_y, dy]) and the coupling's settings, by the command line's rules
    (``jaxal.core.coupling.check``: the same one-line ``ConfigError``s), before any work."""
    if not (isinstance(unpaired, tuple | list) and len(unpaired) == 2):
        raise ValueError(f"unpaired: expected a tuple (x_u [m_x, dx], y_u [m_y, dy]) of unpaired expert and learner "
                         f"samples, got {type(unpaired).__name__}"
                         + (f" of length {len(unpaired)}" if isinstance(unpaired, tuple | list) else ""))
    _check_config(alignment, AlignmentConfig, "alignment")
    if alignment.kind == "none":
        raise ConfigError("alignment.kind", alignment.kind,
                          "gw or fgw: unpaired samples are given (unpaired=), and none couples nothing")
    x_u, y_u = unpaired
    for name, value in (("unpaired.x", x_u), ("unpaired.y", y_u)):
        if _checks._shape_dtype(value) is None:
            _checks.Dims().array(name, value, ("m", "d"))  # not an array: the one-line ValueError
    hyper = _alignment_config.CouplingHyper(alignment.epsilon, alignment.fused_penalty)
    _coupling.check(x_u, y_u, x_pairs, y_pairs, hyper, _alignment_config.coupling_static(alignment),
                    count_key="unpaired")
    dims = _checks.Dims(dx=(np.shape(x_pairs)[1], "x_pairs"), dy=(np.shape(y_pairs)[1], "y_pairs"))
    dims.array("unpaired.x", x_u, ("m_x", "dx"), hint="unpaired expert samples")  # the dtypes (shapes: above)
    dims.array("unpaired.y", y_u, ("m_y", "dy"), hint="unpaired learner samples")
    m_x, m_y = dims.sizes["m_x"][0], dims.sizes["m_y"][0]
    if alignment.top_k > m_y:
        raise ConfigError("alignment.top_k", alignment.top_k,
                          f"at most the {m_y} unpaired learner samples (the heaviest entries of each row of the plan)")
    # The coupled pairs' folds follow their unpaired expert sample (docs/alignment.md): every fold holds some
    # where there are at least n_folds of them (the paired samples alone may be fewer, as on the command line).
    if lscde.n_folds > m_x:
        raise ConfigError("lscde.n_folds", lscde.n_folds, f"at most the number of unpaired expert samples ({m_x})")


def _check_fit_coupled_mapping(x_pairs, y_pairs, unpaired, key, config, alignment, sample_weight, **_) -> None:
    """``fit_coupled_mapping``'s arguments, checked before it is traced."""
    _check_config(config, LSCDEConfig, "lscde")
    _checks.key("key", key)
    _check_pairs(x_pairs, y_pairs, sample_weight)
    _check_unpaired(unpaired, alignment, x_pairs, y_pairs, config)


def _warn_unconverged(result, alignment: AlignmentConfig, **_) -> None:
    """A coupling that stopped on a cap is never silently used: a warning where its flag is concrete (under a
    caller's jit or vmap it is traced: the result's ``coupling.converged`` says it)."""
    cp = result.coupling
    if cp is None or isinstance(cp.converged, jax.core.Tracer) or np.ndim(cp.converged) != 0 or bool(cp.converged):
        return
    warnings.warn(
        f"the coupling of the unpaired samples did not converge ({int(cp.n_iters)} outer iterations of at most "
        f"alignment.n_iters={alignment.n_iters}; or a Sinkhorn solve reached alignment.sinkhorn_iters="
        f"{alignment.sinkhorn_iters}, or the plan is not finite): the mapping was fitted on an unconverged plan "
        "(result.coupling.converged is False); raise alignment.n_iters, or alignment.epsilon",
        RuntimeWarning, stacklevel=3)


@_public(_check_fit_coupled_mapping, static_argnames=("shuffle_folds",), after=_warn_unconverged)
def fit_coupled_mapping(
    x_pairs: jax.Array,
    y_pairs: jax.Array,
    unpaired: tuple[jax.Array, jax.Array],
    *,
    key: jax.Array,
    config: LSCDEConfig = _LSCDE,
    alignment: AlignmentConfig = _ALIGNMENT,
    sample_weight=None,
    shuffle_folds: bool = True,
) -> CoupledMapping:
    """LSCDE p(y|x) on the paired samples plus the pairs of an optimal-transport coupling of unpaired samples
    (beyond the paper: the method ``Proposed (OT)``, docs/alignment.md; ``jaxal.core.pipeline.fit_coupled_mappings``,
    the engine's stage).

    The unpaired samples of each space are coupled by entropic (fused) Gromov-Wasserstein, the paired samples as
    anchors; the ``alignment.top_k`` heaviest entries of each unpaired expert sample's row of the plan become
    weighted pairs, which join the paired samples (weight 1) in ``fit_mapping``'s cross-validated fit, each
    unpaired expert sample's pairs in one fold. A coupling that stopped on a cap warns (``RuntimeWarning`` naming
    ``alignment.n_iters``) and is flagged in the result's ``coupling.converged``.

    Args:
      x_pairs: [n, dx], y_pairs: [n, dy] the paired samples (the anchors: at most as many as unpaired samples).
      unpaired: (x_u [m_x, dx], y_u [m_y, dy]) unpaired expert and learner samples, no correspondence known.
      key: PRNG key (kernel centres, drawn among all pairs; fold assignment when ``shuffle_folds``).
      config: the fit's ``lscde.*`` (``LSCDEConfig``); ``n_folds`` at most m_x.
      alignment: the coupling's ``alignment.*`` (``AlignmentConfig``: kind ``"fgw"`` or ``"gw"``, epsilon and
        fused_penalty traced, top_k, n_iters, min_iters, tol, sinkhorn_iters, sinkhorn_tol; docs/reference.md).
        ``n_unpaired`` is the command line's number of draws and is not read: the arrays are the samples.
      sample_weight: [n] optional 1/0 weights of the paired samples (0 = padding, never an anchor).
      shuffle_folds: static; random balanced folds (True), or the engine's (False: the paired samples by index,
        the coupled pairs by their unpaired expert sample's index), which gives the engine's fit (to float32
        rounding: another compiled program of the same stage).
    Returns:
      ``CoupledMapping`` (``mapping``: an ``LSCDEMap``; ``coupling``: the ``Coupling``).
    """
    fitted, cp = _fit_coupled(x_pairs, y_pairs, unpaired, key, config, alignment, sample_weight, shuffle_folds)
    return CoupledMapping(fitted, cp)


def _fit_coupled(x_pairs, y_pairs, unpaired, key, config: LSCDEConfig, alignment: AlignmentConfig, sample_weight,
                 shuffle_folds: bool) -> tuple[LSCDEMap, Coupling]:
    static, hyper = _rules.split(config, convert=_float)
    c_static = _alignment_config.coupling_static(alignment)
    c_hyper = _rules.hyper_part(alignment, convert=_float)
    x, y = _float(x_pairs), _float(y_pairs)
    x_u, y_u = (_float(v) for v in unpaired)
    weight = jnp.ones((x.shape[0],), x.dtype) if sample_weight is None else _float(sample_weight)
    maps, cp = _pipeline.fit_coupled_mappings(
        key, x, y, weight, x_u, y_u, jnp.ones((x_u.shape[0],), x.dtype), jnp.ones((y_u.shape[0],), x.dtype), hyper,
        static, c_hyper, c_static, top_k=alignment.top_k, shuffle_folds=shuffle_folds)
    return _pipeline.proposed_mapping(maps, static.bandwidth), cp


def _positive_ints(**sizes) -> None:
    """Static sizes (iterations, samples, kernels, ...): integers >= 1, or one line naming the first bad one."""
    for name, size in sizes.items():
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise ValueError(f"{name}: expected an integer >= 1, got {size!r}")


def _one_of(name: str, value, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: one of {list(allowed)}")


def _check_pairs(x_pairs, y_pairs, sample_weight=None) -> _checks.Dims:
    """Paired samples x [n, dx], y [n, dy] and optional weights [n]; the Dims they fix (n, dx, dy)."""
    dims = _checks.Dims()
    dims.array("x_pairs", x_pairs, ("n", "dx"), hint="one row per paired sample")
    dims.array("y_pairs", y_pairs, ("n", "dy"), hint="one row per paired sample, as x_pairs")
    if sample_weight is not None:
        dims.array("sample_weight", sample_weight, ("n",))
    return dims


def _check_fit_linear_mapping(x_pairs, y_pairs, sample_weight, **_) -> None:
    """``fit_linear_mapping``'s arguments, checked before it is traced."""
    _check_pairs(x_pairs, y_pairs, sample_weight)


@_public(_check_fit_linear_mapping)
def fit_linear_mapping(x_pairs: jax.Array, y_pairs: jax.Array, sample_weight=None) -> LinearMap:
    """Least squares y = A x + b on paired samples (the baseline of sec. IV-C).

    Args:
      x_pairs: [n, dx]; y_pairs: [n, dy]; sample_weight: [n] optional weights (0 = padding).
    Returns:
      ``LinearMap`` (minimum-norm solution where the samples are degenerate).
    """
    x, y = _float(x_pairs), _float(y_pairs)
    weight = jnp.ones((x.shape[0],), x.dtype) if sample_weight is None else _float(sample_weight)
    return _mapping.fit_linear(x, y, weight)


# ---------------------------------------------------------------------------------------------------------
# Tabular agent MDPs


# The one tabular MDP type (``jaxal.core.tabular``): successor lists next_state int32[S, A, B] and prob [S, A, B]
# (deterministic: B = 1, prob 1), the agent features y(s) [S, dy], the start distribution d_0 ``initial`` [S] and
# the stay action (-1: none). ``jaxal.from_gymnasium`` returns it too (with no features: [S, 0]).
TabularMDP = _tabular.TabularMDP

_TABULAR = "a jaxal.TabularMDP (jaxal.tabular_mdp, jaxal.grid_mdp, jaxal.from_gymnasium)"
_NO_FEATURES = ("agent_mdp: has no agent features y(s) (state_features [S, 0], as jaxal.from_gymnasium reads a "
                "model); make the learner with jaxal.tabular_mdp(model, state_features)")


def _check_mdp(agent_mdp, name: str = "agent_mdp", need_features: bool = True) -> _checks.Dims:
    """A TabularMDP whose arrays agree (S, A, B, dy), with agent features where they are needed."""
    _checks.instance(name, agent_mdp, TabularMDP, _TABULAR)
    dims = _checks.Dims()
    dims.array(f"{name}.next_state", agent_mdp.next_state, ("S", "A", "B"), "int")
    dims.array(f"{name}.prob", agent_mdp.prob, ("S", "A", "B"))
    if need_features:
        if np.ndim(agent_mdp.state_features) == 2 and np.shape(agent_mdp.state_features)[1] == 0:
            raise ValueError(_NO_FEATURES)
        dims.array(f"{name}.state_features", agent_mdp.state_features, ("S", "dy"))
    dims.array(f"{name}.initial", agent_mdp.initial, ("S",))
    return dims


def _as_jax(m: TabularMDP) -> TabularMDP:
    """The MDP's arrays as the kernels take them (a model as ``from_gymnasium`` reads it holds NumPy arrays)."""
    return TabularMDP(jnp.asarray(m.next_state, jnp.int32), _float(m.prob), _float(m.state_features),
                      _float(m.initial), jnp.asarray(m.stay_action, jnp.int32))


def _concrete(*arrays) -> bool:
    return not any(isinstance(a, jax.core.Tracer) for a in arrays)


def tabular_mdp(next_state, state_features, initial=None, stay_action: int | None = None, prob=None) -> TabularMDP:
    """Build a ``TabularMDP``, deterministic or stochastic.

    A deterministic table is ``[S, A]`` (or ``[S, A, 1]``); successor lists with more branches ``[S, A, B]`` are a
    stochastic model and need their probabilities: ``prob`` of the same shape (checked as a transition model:
    successors in 0..S-1, each row (s, a) summing to 1). Such a table alone is rejected: read as a deterministic
    one it would mean nothing.

    Args:
      next_state: int[S, A] successor table, or int[S, A, B] successor lists (with ``prob``), or a
        ``jaxal.TabularMDP`` (e.g. ``jaxal.from_gymnasium(env)``: its successor lists, probabilities, start
        distribution and stay action; ``prob``, ``initial`` and ``stay_action`` default to them).
      state_features: [S, dy] agent features of each state (gymnasium gives none: e.g. FrozenLake's (row, col)).
      initial: [S] non-negative start weights (normalised here); default uniform over the states (a model's
        ``initial``).
      stay_action: the index of the "stay" action, or -1 (the default; a model's own).
      prob: None (a deterministic table) or [S, A, B] the successors' probabilities.
    Returns:
      ``TabularMDP`` (B = 1 for a deterministic table).
    """
    if isinstance(next_state, _tabular.TabularMDP):
        model = next_state
        next_state = model.next_state
        prob = model.prob if prob is None else prob
        initial = model.initial if initial is None else initial
        stay_action = int(model.stay_action) if stay_action is None else stay_action
    stay_action = -1 if stay_action is None else stay_action
    dims = _checks.Dims()
    if prob is None:
        if np.ndim(next_state) == 3 and np.shape(next_state)[2] != 1:
            raise ValueError(f"next_state: a 3-D table {_checks._shape_text(np.shape(next_state))} is a stochastic "
                             "model [S, A, B]: pass its probabilities prob [S, A, B] too (a deterministic table is "
                             "[S, A])")
        if np.ndim(next_state) == 3:
            next_state = next_state[..., 0]
        dims.array("next_state", next_state, ("S", "A"), "int")
    else:
        dims.array("next_state", next_state, ("S", "A", "B"), "int", hint="successor lists, with prob")
        dims.array("prob", prob, ("S", "A", "B"))
        if _concrete(next_state, prob):
            _mdp.check_successor_lists(next_state, prob, "prob")
    dims.array("state_features", state_features, ("S", "dy"), hint="one row per state")
    if initial is not None:
        dims.array("initial", initial, ("S",))
    if isinstance(stay_action, bool) or not isinstance(stay_action, int | np.integer) or not (
            -1 <= stay_action < dims.sizes["A"][0]):
        raise ValueError(f"stay_action: expected -1 (none) or an action index in 0..{dims.sizes['A'][0] - 1}, got "
                         f"{stay_action!r}")
    next_state = jnp.asarray(next_state, jnp.int32)
    n_states = next_state.shape[0]
    init = jnp.ones((n_states,)) if initial is None else _float(initial)
    if prob is None:
        return _tabular.deterministic(next_state, _float(state_features), init / jnp.sum(init), int(stay_action),
                                      jnp.result_type(float))
    return TabularMDP(next_state, _float(prob), _float(state_features), init / jnp.sum(init),
                      jnp.asarray(stay_action, jnp.int32))


def grid_mdp(shape: tuple[int, ...]) -> TabularMDP:
    """A d-dimensional grid with moves {-1, 0, 1}^d clipped at the border (the paper's grid worlds, sec. IV-A).

    States are in C order over ``shape``; the state features are the 1-based coordinates; d_0 is uniform.

    Args:
      shape: static grid size per axis, e.g. (15, 15).
    Returns:
      ``TabularMDP`` with S = prod(shape) states and 3^d actions.
    """
    if not (isinstance(shape, tuple | list) and shape and all(
            isinstance(n, int | np.integer) and not isinstance(n, bool) and n >= 1 for n in shape)):
        raise ValueError(f"shape: expected a non-empty tuple of integers >= 1 (cells per axis), got {shape!r}")
    next_state, coords, stay = _mdp.grid_next_state(tuple(int(n) for n in shape))
    return tabular_mdp(next_state, coords + 1, stay_action=stay)


MDPSolution = _tabular.Solution  # values, q, policy (stay wins ties, then the lowest index), residual, sweeps


def _check_value_iteration(next_state, reward, gamma, prob, n_sweeps, **_) -> None:
    """``value_iteration``'s arguments, checked before it is traced."""
    _positive_ints(n_sweeps=n_sweeps)
    dims = _checks.Dims()
    if prob is None:
        if np.ndim(next_state) == 3 and np.shape(next_state)[2] != 1:
            raise ValueError("next_state: a 3-D table [S, A, B] is a stochastic model: pass prob [S, A, B] too")
        dims.array("next_state", next_state[..., 0] if np.ndim(next_state) == 3 else next_state, ("S", "A"), "int")
    else:
        dims.array("next_state", next_state, ("S", "A", "B"), "int")
        dims.array("prob", prob, ("S", "A", "B"))
    dims.array("reward", reward, ("S",), hint="one reward per state")
    _checks.scalar("gamma", gamma)


@_public(_check_value_iteration, static_argnames=("n_sweeps", "tol"))
def value_iteration(next_state: jax.Array, reward: jax.Array, *, gamma=REIRLConfig.gamma,
                    n_sweeps: int = VIConfig.n_sweeps, tol: float = VIConfig.tol, prob=None):
    """Classical value iteration V <- max_a R + gamma E[V(s')] until converged (paper sec. III-D).

    Args:
      next_state: int32[S, A] successor table, or int32[S, A, B] successor lists with ``prob``; reward: [S] reward
        received in each state; gamma: [] discount.
      n_sweeps: static cap on the sweeps; tol: static relative tolerance, stop at max|V_n - V_(n-1)| <= tol max|V_n|
        (> 0; a tiny value runs to the cap or an exact fixed point, the fixed-count algorithm).
      prob: None (deterministic) or [S, A, B] the successors' probabilities.
    Returns:
      (V [S], residual []).
    """
    _check_tolerance("tol", tol)
    next_state, reward, gamma = jnp.asarray(next_state, jnp.int32), _float(reward), _float(gamma)
    if prob is None and next_state.ndim == 3:  # one branch: a deterministic table [S, A, 1]
        next_state = next_state[..., 0]
    if prob is None:
        return _mdp.value_iteration(next_state, reward, gamma, n_sweeps, tol)
    out = _mdp.solve_values_stochastic(next_state, _float(prob), reward, gamma, n_sweeps, tol)
    return out.values, out.residual


def _check_tolerance(name: str, tol) -> None:
    if not (isinstance(tol, int | float) and 0 < float(tol) <= 1):
        raise ValueError(f"{name}={tol!r}: a tolerance in (0, 1]")


def _check_solve(agent_mdp, reward, gamma, n_sweeps, **_) -> None:
    """``solve``'s arguments, checked before it is traced."""
    _positive_ints(n_sweeps=n_sweeps)
    dims = _check_mdp(agent_mdp, need_features=False)
    dims.array("reward", reward, ("S",), hint="one reward per state of agent_mdp")
    _checks.scalar("gamma", gamma)


@_public(_check_solve, static_argnames=("n_sweeps", "tol"))
def solve(agent_mdp: TabularMDP, reward: jax.Array, *, gamma=REIRLConfig.gamma, n_sweeps: int = VIConfig.n_sweeps,
          tol: float = VIConfig.tol) -> MDPSolution:
    """Value iteration and the deterministic greedy policy for a state reward (Algorithm 1, line 6).

    Ties among actions (within a relative 1e-5 of the best) go to the stay action, then the lowest index, so a
    constant reward leaves the agent still (docs/design.md 3.4). A stochastic MDP (B > 1 branches) uses the
    expected next value sum_b prob[s, a, b] V(next_state[s, a, b]).

    Args:
      agent_mdp: the MDP (a ``TabularMDP``; a model as ``from_gymnasium`` reads it needs no features);
        reward: [S]; gamma: [] discount; n_sweeps: static cap on the sweeps; tol: static relative tolerance
        (see ``value_iteration``).
    Returns:
      ``MDPSolution``.
    """
    _check_tolerance("tol", tol)
    return _tabular.solve(_as_jax(agent_mdp), _float(reward), _float(gamma), n_sweeps, tol)


def _check_sample_trajectories(key, agent_mdp, n, horizon, policy, starts, **_) -> None:
    """``sample_trajectories``'s arguments, checked before it is traced."""
    _checks.key("key", key)
    dims = _check_mdp(agent_mdp, need_features=False)
    _positive_ints(n=n, horizon=horizon)
    if policy is not None:
        if np.ndim(policy) == 2:
            dims.array("policy", policy, ("S", "A"), "bool", hint="allowed actions per state")
        else:
            dims.array("policy", policy, ("S",), "int", hint="one action per state, or a bool [S, A] mask")
    if starts is not None:
        _checks.Dims(n=(n, "n")).array("starts", starts, ("n",), "int")


@_public(_check_sample_trajectories, static_argnames=("n", "horizon"))
def sample_trajectories(
    key: jax.Array, agent_mdp: TabularMDP, *, n: int, horizon: int, policy=None, starts=None
) -> jax.Array:
    """Trajectories of states in a tabular MDP (for REIRL's samples, or an expert's demonstrations).

    In a stochastic MDP each step draws the action as in a deterministic one (the same draws from the same key),
    then the outcome from ``prob[s, a, :]``.

    Args:
      key: PRNG key.
      agent_mdp: the MDP (a ``TabularMDP``; a model as ``from_gymnasium`` reads it needs no features).
      n: static number of trajectories; horizon: static number of states per trajectory (t = 0 is the start).
      policy: None (a uniform random policy: REIRL's sampling policy), int[S] (a deterministic policy), or
        bool[S, A] (uniform among the allowed actions of each state, e.g. all optimal actions).
      starts: int[n] start states; default drawn from ``agent_mdp.initial``.
    Returns:
      int32[n, horizon] visited states.
    """
    agent_mdp = _as_jax(agent_mdp)
    k_start, k_walk = jax.random.split(key)
    n_states, n_actions = agent_mdp.next_state.shape[:2]
    if starts is None:
        starts = jax.random.categorical(k_start, jnp.log(agent_mdp.initial), shape=(n,))
    if policy is None:
        mask = jnp.ones((n_states, n_actions), bool)
    else:
        policy = jnp.asarray(policy)
        mask = policy.astype(bool) if policy.ndim == 2 else jax.nn.one_hot(policy, n_actions, dtype=bool)
    return _tabular.walks(k_walk, agent_mdp, mask, jnp.asarray(starts, jnp.int32), horizon)


def _check_features(features, dims: _checks.Dims, name: str = "features") -> None:
    """Reward features whose centres live in the agent space of ``dims`` (dy)."""
    _checks.instance(name, features, Features, "reward features (jaxal.onehot_features, rbf_features, "
                                                 "identity_features)")
    dims.array(f"{name}.centres", features.centres, ("K", "dy"), hint="the agent features' dimension")


def trajectory_features(
    agent_mdp: TabularMDP, features: Features, trajectories: jax.Array, gamma=REIRLConfig.gamma,
    implicit: bool = False
):
    """Discounted reward-feature counts f^tau = sum_{t<H} gamma^t psi(y(s_t)) of each trajectory (docs/design.md 3.3).

    Args:
      agent_mdp: the MDP (its ``state_features`` give y(s)).
      features: reward features psi.
      trajectories: int32[N, H] states.
      gamma: [] discount rate.
      implicit: for one-hot features, return the implicit ``VisitCounts`` (no dense [N, K] matrix; ``reirl``
        accepts either) instead of a dense matrix.
    Returns:
      [N, K] dense counts, or ``VisitCounts``.
    """
    dims = _check_mdp(agent_mdp)
    _check_features(features, dims)
    dims.array("trajectories", trajectories, ("N", "H"), "int", hint="states, one row per trajectory")
    _checks.scalar("gamma", gamma)
    gamma = _float(gamma)
    traj = jnp.asarray(trajectories, jnp.int32)
    psi_table = features.psi(agent_mdp.state_features)  # [S, K]
    if implicit and features.kind == "onehot":
        index = jnp.argmax(psi_table, axis=1).astype(jnp.int32)  # the feature each state lights up
        return VisitCounts(index[traj], gamma ** jnp.arange(traj.shape[1], dtype=psi_table.dtype))
    return _tabular.visit_features(traj, agent_mdp.n_states, gamma, psi_table)


# ---------------------------------------------------------------------------------------------------------
# REIRL and Algorithm 1 end to end


def _check_reirl(f_hat, F, config, **_) -> None:
    """``reirl``'s arguments, checked before it is traced."""
    _check_config(config, REIRLConfig, "reirl")
    _check_counts(f_hat, F)


@_public(_check_reirl)
def reirl(f_hat: jax.Array, F, *, config: REIRLConfig = _REIRL) -> REIRLResult:
    """Relative-entropy IRL (Boularias, Kober, Peters 2011; Algorithm 1, line 5; docs/design.md 3.3).

    Maximises the dual g(theta) = theta^T f_hat - log((1/N) sum_i exp(theta^T f_i)) - eps |theta|_1 (the margin
    of eq. 1) by accelerated proximal gradient ascent (FISTA with adaptive restart) from theta = 0, with a bounded
    backtracking line search that restarts at ``step_size`` every iteration, until converged: the proximal-gradient
    norm <= tol |f_hat| (a bounded dual), or theta / |theta| moved <= direction_tol over ``window`` iterations.
    Where the dual is unbounded (f_hat farther than eps outside the hull of the samples) |theta| grows with the
    iterations while its direction, and argmax theta^T psi, settle: expected.

    Args:
      f_hat: [K] the demonstrations' feature expectation (``LSCDEMap.feature_expectation``).
      F: [N, K] feature counts of N trajectories of a uniform random policy in the agent MDP
        (``trajectory_features``), dense or ``VisitCounts``.
      config: the command line's ``reirl.*`` (``REIRLConfig``): epsilon (the margin) and step_size (t0) traced,
        an array under ``jax.vmap`` too; n_iters (the cap), max_backtracks, ladder_chunk (speed only), tol,
        direction_tol, window, accelerate, until_converged (False runs exactly n_iters iterations), batch_layout
        static (``jaxal.core.reirl.reirl``; docs/reference.md). gamma and n_samples are ``apprenticeship``'s.
    Returns:
      ``REIRLResult`` (theta [K], theta_half [K], grad_norm [], step [], nonfinite_steps [], ladder_chunks [],
      n_iters [] used, stop_reason [] an index into ``jaxal.core.reirl.STOP_REASONS``).
    """
    static, hyper = _rules.split(config, convert=_float)
    return _pipeline.estimate_reward(_float(f_hat), F, hyper, static)


def _check_counts(f_hat, F) -> None:
    """f_hat [K] and the samples' counts F: dense [N, K], or ``VisitCounts`` (states int[N, H], discount [H])."""
    dims = _checks.Dims()
    dims.array("f_hat", f_hat, ("K",), hint="the demonstrations' feature expectation")
    if isinstance(F, VisitCounts):
        dims.array("F.states", F.states, ("N", "H"), "int")
        dims.array("F.discount", F.discount, ("H",))
    else:
        dims.array("F", F, ("N", "K"), hint="feature counts of N sampled trajectories, or VisitCounts")


class ApprenticeshipResult(NamedTuple):
    """Outcome of Algorithm 1 for one problem (shapes: K reward features, S agent states)."""

    mapping: LSCDEMap | LinearMap  # the fitted expert -> agent mapping
    f_hat: jax.Array  # [K] the demonstrations' feature expectation in the agent space (eq. 7)
    n_fallbacks: jax.Array  # [] int32 demonstration samples where LSCDE fell back to the nearest centre
    reirl: REIRLResult  # REIRL's outcome (theta, diagnostics)
    reward: jax.Array  # [S] R_hat(s) = theta^T psi(y(s))
    values: jax.Array  # [S] optimal values under R_hat
    policy: jax.Array  # int32[S] greedy policy under R_hat
    goal: jax.Array  # int32 [] argmax_s R_hat(s) (the lowest index among ties)
    vi_residual: jax.Array  # [] value iteration's last-sweep residual
    # The coupling of the unpaired samples the mapping was fitted with (``unpaired=``; its ``converged`` and
    # ``n_iters`` say whether it stopped on its rule), None without them.
    coupling: Coupling | None = None


def _mapping_row(mapping: str) -> _methods.Method:
    """The method table's row of ``mapping``: ``"lscde"``, ``"linear"`` or a method of the tables with a mapping."""
    row = _methods.TABLE.get(_methods.ALIASES.get(mapping, mapping))
    if row is None or row.mapping is None:
        names = [m for m, r in _methods.TABLE.items() if r.mapping is not None]
        raise ValueError(f"mapping={mapping!r}: 'lscde' or 'linear' (or one of {names})")
    return row


def _check_apprenticeship(key, pairs, demos_x, agent_mdp, features, mapping, expectation, horizon, lscde, reirl, vi,
                          unpaired, alignment, **_) -> None:
    """``apprenticeship``'s arguments, checked before it is traced."""
    row = _mapping_row(mapping)
    if unpaired is None and row.coupled:
        raise ValueError(f"mapping={mapping!r} fits on the paired samples plus coupled unpaired ones: pass "
                         "unpaired=(x_u [m_x, dx], y_u [m_y, dy]) and alignment=jaxal.AlignmentConfig(kind='fgw')")
    if unpaired is not None and row.mapping != "lscde":
        raise ValueError(f"unpaired: mapping={mapping!r} takes no unpaired samples (the coupled fit is LSCDE's: "
                         "'lscde' or 'Proposed (OT)')")
    _one_of("expectation", expectation, _defaults.EXPECTATIONS)
    if row.mapping == "linear" and expectation != "mean":
        raise ValueError(f"a linear mapping has no density: expectation={expectation!r}; use 'mean'")
    _check_config(lscde, LSCDEConfig, "lscde")
    _check_config(reirl, REIRLConfig, "reirl")
    _check_config(vi, VIConfig, "vi")
    _checks.key("key", key)
    if not (isinstance(pairs, tuple | list) and len(pairs) == 2):
        raise ValueError(f"pairs: expected a tuple (x_pairs [n, dx], y_pairs [n, dy]), got {type(pairs).__name__}"
                         + (f" of length {len(pairs)}" if isinstance(pairs, tuple | list) else ""))
    x_pairs, y_pairs = pairs
    dims = _check_pairs(x_pairs, y_pairs)
    if unpaired is not None:
        _check_unpaired(unpaired, alignment, x_pairs, y_pairs, lscde)
    elif row.mapping == "lscde":
        _check_folds(lscde, dims.sizes["n"][0])
    dims.array("demos_x", demos_x, ("M", "H", "dx"), hint="one [H, dx] walk per demonstration; pad short ones "
               "with their final state")
    dims.sizes.pop("n")  # the agent MDP's axes are its own, only dy is shared with y_pairs
    mdp_dims = _check_mdp(agent_mdp)
    dims.array("agent_mdp.state_features", agent_mdp.state_features, ("S", "dy"))
    _check_features(features, mdp_dims)
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1):
        raise ValueError(f"horizon: expected None (the demonstrations' H) or an integer >= 1, got {horizon!r}")


def _unread_alignment(arguments: dict) -> None:
    """Without unpaired samples the alignment config is not read: the default stands in for it, so that passing
    one does not compile another program."""
    if arguments["unpaired"] is None:
        arguments["alignment"] = _ALIGNMENT


@_public(_check_apprenticeship, static_argnames=("mapping", "expectation", "horizon", "shuffle_folds"),
         after=_warn_unconverged, prepare=_unread_alignment)
def apprenticeship(
    key: jax.Array,
    pairs: tuple[jax.Array, jax.Array],
    demos_x: jax.Array,
    agent_mdp: TabularMDP,
    features: Features,
    *,
    mapping: str = "lscde",
    expectation: str = "mean",
    horizon: int | None = None,
    shuffle_folds: bool = True,
    lscde: LSCDEConfig = _LSCDE,
    reirl: REIRLConfig = _REIRL,
    vi: VIConfig = _VI,
    unpaired: tuple[jax.Array, jax.Array] | None = None,
    alignment: AlignmentConfig = _ALIGNMENT,
) -> ApprenticeshipResult:
    """Algorithm 1 end to end: LSCDE -> eq. 7 feature expectation -> REIRL -> value iteration -> greedy policy.

    The expert is seen only through its features; the agent lives in a tabular MDP with its own features.

    1. (line 3) ``fit_mapping`` on the paired samples (or ``fit_linear_mapping`` with ``mapping="linear"``;
       with ``unpaired``, ``fit_coupled_mapping`` on the paired samples plus the coupled unpaired ones);
    2. (line 4) f_hat of the demonstrations in the agent space (eq. 7, generalised to psi; ``expectation``);
    3. (line 5) REIRL against ``reirl.n_samples`` trajectories of a uniform random policy from
       ``agent_mdp.initial``, of the demonstrations' horizon (docs/design.md 3.3: the same H, or the reward's level
       drifts);
    4. (line 6) value iteration on R_hat(s) = theta^T psi(y(s)) and the greedy policy.

    Args:
      key: PRNG key (split into the mapping's and the REIRL samples' keys).
      pairs: (x_pairs [n, dx], y_pairs [n, dy]) paired samples.
      demos_x: [M, H, dx] expert demonstrations in the expert feature space (pad a demonstration that ends
        early with its final state).
      agent_mdp: the agent's ``TabularMDP``, deterministic or stochastic (``tabular_mdp``; a gymnasium environment:
        ``jaxal.tabular_mdp(jaxal.from_gymnasium(env), state_features)``).
      features: the agent's reward features psi.
      mapping: static, ``"lscde"`` (the proposed method) or ``"linear"`` (the sec. IV-C baseline), or a method of
        the tables with a mapping (``jaxal.core.methods.TABLE``: ``"Proposed (density)"``, ...).
      expectation: static, ``"mean"`` (psi(E[y|x]), Algorithm 1) or ``"density"`` (E_{p(y|x)} psi(y)).
      horizon: static, REIRL's sampled trajectories' states (default H of demos_x).
      shuffle_folds: static, see ``fit_mapping``.
      lscde, reirl, vi: the stages' configs, the command line's ``lscde.*``, ``reirl.*`` and ``vi.*``
        (``LSCDEConfig``, ``REIRLConfig``, ``VIConfig``; docs/reference.md). ``reirl.gamma`` is the discount of
        the features, REIRL and value iteration; gamma, epsilon, step_size and the grids are traced (no
        recompile).
      unpaired: None, or (x_u [m_x, dx], y_u [m_y, dy]) unpaired expert and learner samples: the LSCDE mapping is
        then fitted on the paired samples plus the pairs of their coupling (the method ``Proposed (OT)``;
        ``fit_coupled_mapping``, docs/alignment.md); ``lscde.n_folds`` at most m_x.
      alignment: the coupling's config, the command line's ``alignment.*`` (``AlignmentConfig``; its kind
        ``"fgw"`` or ``"gw"`` where ``unpaired`` is given, not read without it).
    Returns:
      ``ApprenticeshipResult``; with ``unpaired`` its ``coupling`` (a coupling that stopped on a cap warns,
      naming ``alignment.n_iters``, and has ``coupling.converged`` False).
    """
    row = _mapping_row(mapping)
    x_pairs, y_pairs = pairs
    k_map, k_samples = jax.random.split(key)
    demos_x = _float(demos_x)
    reirl_static, reirl_hyper = _rules.split(reirl, convert=_float)
    gamma = reirl_hyper.gamma
    cp = None
    if row.mapping == "lscde":
        config = lscde if row.bandwidth is None else dataclasses.replace(lscde, bandwidth=row.bandwidth)
        if unpaired is None:
            fitted = _fit_mapping(x_pairs, y_pairs, k_map, config, None, shuffle_folds)
        else:
            fitted, cp = _fit_coupled(x_pairs, y_pairs, unpaired, k_map, config, alignment, None, shuffle_folds)
    else:
        fitted = fit_linear_mapping(x_pairs, y_pairs)
    f_hat, n_fallbacks = _pipeline.demo_feature_expectation(fitted, features, demos_x, gamma,
                                                            row.expectation or expectation)
    traj = sample_trajectories(k_samples, agent_mdp, n=reirl_static.n_samples,
                               horizon=demos_x.shape[1] if horizon is None else horizon)
    F = trajectory_features(agent_mdp, features, traj, gamma, implicit=True)
    res = _pipeline.estimate_reward(f_hat, F, reirl_hyper, reirl_static)
    reward = features.psi(agent_mdp.state_features) @ res.theta
    sol = solve(agent_mdp, reward, gamma=gamma, n_sweeps=vi.n_sweeps, tol=vi.tol)
    goal = jnp.argmax(reward).astype(jnp.int32)
    return ApprenticeshipResult(fitted, f_hat, n_fallbacks, res, reward, sol.values, sol.policy, goal, sol.residual,
                                cp)
