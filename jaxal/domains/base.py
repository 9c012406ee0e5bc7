"""The Domain interface: what Algorithm 1 needs from a domain, and nothing domain-specific beyond it; and the
``DomainSpec`` through which a domain plugs into jaxal by name (docs/domains.md).

A domain is a NamedTuple of pure functions plus a params pytree of arrays. The engine
(``jaxal.engine.repetition``) calls these functions for ONE repetition and ONE condition (condition index ``c`` is
a traced int32 scalar, so the condition axis can be added with ``jax.vmap``); it never looks inside
``params``.

Observations ("obs") are whatever the domain uses to denote agent states along a trajectory: state indices
(int32) for tabular domains, feature vectors for continuous ones. ``trajectory_features`` turns them into
discounted reward-feature counts sum_t gamma^t psi(y(s_t)), so the pipeline never needs to know which it is
(and a tabular domain can count visits with a scatter instead of materialising one-hot vectors).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax

from jaxal.core.features import FeatureMap

if TYPE_CHECKING:
    from jaxal.config import Settings

# What ``Domain.evaluate`` may return besides its metrics: the learned reward and policy, saved to artifacts.npz
# (per condition, method, sweep point and repetition) and never tabulated.
LEARNED_OUTPUTS = ("R_hat", "greedy_policy")


class PaperRef(NamedTuple):
    """Which of the paper's tables an output table reproduces (``jaxal/paper_values.csv``, ``jaxal.paper``).

    ``table`` is the paper's name for it (``I`` .. ``IV``, ``Fig. 5``); ``columns`` maps each of the run's
    condition labels that is the paper's own task to the paper's column (a condition left out, e.g. a goal the
    paper did not run, gets no paper value). The metrics and methods are matched by name.
    """

    table: str
    columns: dict


class TableSpec(NamedTuple):
    """One output table: its file name, title, metrics, column labels and printed digits.

    ``method_labels`` maps a method to the name its rows carry (e.g. ``Proposed`` -> ``LSCDE``); None keeps the
    methods' own names. ``paper``: the paper's table beside which this one is shown (its rows, a verdict per cell
    and a summary line), or None. ``note``: a one-line reading printed under the table (why a row looks as it
    does), or None.
    """

    name: str
    title: str
    metrics: tuple[str, ...]
    labels: dict
    digits: int = 2
    method_labels: dict | None = None
    paper: PaperRef | None = None
    note: str | None = None


class ForwardRLResult(NamedTuple):
    """What a host forward-RL stage returns (a domain's ``forward_rl``, run after the batch; docs/design.md 2).

    Fields:
      metrics: name -> [C, M, n_sweep, n_reps] per-repetition metrics, merged into the batch's metrics (so the
        tables and results.json's ``per_repetition`` hold them like any other metric).
      summary: entries added to results.json's ``summary``.
      domain_results: results.json's ``domain_results`` (the domain's own extra fields).
      compile_s, run_s: the stage's compile and run seconds (added to the batch's in results.json's ``timing``).
      data: host arrays the domain's figures read besides the batch (not written to results.json).
      artifacts: name -> [C, M, n_sweep, n_reps, ...] learned arrays saved to artifacts.npz beside the batch's
        (e.g. the actor and critic weights), or None.
    """

    metrics: dict
    summary: dict
    domain_results: dict
    compile_s: float
    run_s: float
    data: Any = None
    artifacts: dict | None = None


class Domain(NamedTuple):
    """One domain of the paper (sec. IV), as pure functions over ``params``.

    Fields:
      name: the domain's config name (``grid3d2d``, ``linkarms``, ``mc2pendulum``).
      condition_labels: one label per goal condition, e.g. ``("(7,7,7)", "(12,12,3)")``.
      feature_kind: reward feature map psi in the agent space: ``onehot`` | ``identity`` | ``rbf``.
      feature_map: the parameters of psi (agent state features for ``onehot``, lattice for ``rbf``).
      params: pytree of arrays (MDP tables, features, goals); passed to every function below.
      paired_samples(params, key, n_max) -> (x [n_max, dx], y [n_max, dy]): corresponding points
        (x^c_i, y^c_i), i.i.d. or in a random order, so that any prefix is a valid smaller sample set.
      expert_demos(params, key, c) -> x [M, H, dx]: expert demonstrations in the EXPERT feature space,
        padded with their final state to the horizon H.
      agent_demos(params, key, c, kind) -> obs [M, H, ...]: agent-space demonstrations for the baselines,
        ``kind`` in {"optimal", "random"} (a static Python string).
      reirl_samples(params, key) -> obs [N, H, ...]: REIRL's sampled trajectories in the agent MDP
        (uniform random policy, from the task's own initial-state distribution d_0).
      trajectory_features(params, obs [M, H, ...], gamma) -> [M, K]: discounted reward-feature counts, a dense
        matrix or, for one-hot features, the implicit ``jaxal.core.reirl.VisitCounts`` (the pipeline only
        averages it, ``pipeline.mean_features``, and hands it to ``reirl.reirl``).
      evaluate(params, c, theta, theta_half, gamma) -> dict[str, Array]: forward RL on R_hat = theta^T psi
        and the domain's metrics for condition c, as a flat dict of arrays with a fixed shape (``theta_half``,
        REIRL's iterate at half its iterations, tells whether argmax R_hat had settled). Besides the metrics
        it may return the ``LEARNED_OUTPUTS``: ``R_hat`` [n_states] (the estimated reward over the agent's states
        or lattice) and ``greedy_policy`` [n_states] (tabular), saved to artifacts.npz, not tabulated.
      condition_has_truth: per condition, whether the agent has a ground-truth goal (an Optimal
        baseline); where it has none the report leaves the Optimal row out of that condition.
      tabular_model: None, or params -> (``jaxal.core.mce.TabularModel``, horizon H): the learner's tabular model
        (successor lists with probabilities, reward features, the demonstrations' start distribution) and the
        number of states of a trajectory, for model-based reward estimators (MCE IRL, ``irl.solvers``). H must be
        the horizon of ``trajectory_features``' counts, so that the model's feature expectation is f_hat's.
      unpaired_samples: None, or (params, k_x, k_y, m) -> (x_u [m, Dx], y_u [m, Dy]): m expert and m agent
        samples drawn independently (from keys of their own, so no expert sample knows its counterpart), for the
        coupling of a method such as ``Proposed (OT)`` (docs/alignment.md); a domain without it cannot run one.
    """

    name: str
    condition_labels: tuple[str, ...]
    condition_has_truth: tuple[bool, ...]
    feature_kind: str
    feature_map: FeatureMap
    params: Any
    paired_samples: Callable[[Any, jax.Array, int], tuple[jax.Array, jax.Array]]
    expert_demos: Callable[[Any, jax.Array, jax.Array], jax.Array]
    agent_demos: Callable[[Any, jax.Array, jax.Array, str], jax.Array]
    reirl_samples: Callable[[Any, jax.Array], jax.Array]
    trajectory_features: Callable[[Any, jax.Array, jax.Array], jax.Array]
    evaluate: Callable[[Any, jax.Array, jax.Array, jax.Array, jax.Array], dict]
    tabular_model: Callable[[Any], tuple[Any, int]] | None = None
    unpaired_samples: Callable[[Any, jax.Array, jax.Array, int], tuple[jax.Array, jax.Array]] | None = None


class DomainSpec(NamedTuple):
    """A domain as a plug-in: what jaxal needs to configure, validate, build and report it.

    Each domain module ends with ``SPEC = DomainSpec(...)``, registered by name in the entry-point group
    ``jaxal.domains`` (jaxal.registry; the built-in domains in jaxal's own pyproject.toml, exactly like a
    third-party package). Everything but ``name`` is only imported when the domain is used.

    Fields:
      name: the domain's config name (``domain=<name>``; the entry point's name and ``Config.name``'s default).
      Config: frozen dataclass of the ``domain.*`` keys, its per-field rules beside its fields (``jaxal.rules``).
      validate(settings): raises ``ConfigError``; calls ``config.validate_common`` (the sections, the Config's
        field rules, the shared sizes), then the domain's cross-field rules.
      build(settings) -> Domain: the domain's arrays and pure functions (the ``Domain`` above).
      tables(settings) -> list of table specs: which metrics of ``Domain.evaluate`` go in which output table.
      figures(result, domain, settings, out_dir): optional figures after the batch; None: no figures. With a
        ``forward_rl`` stage they are called as figures(result, domain, settings, out_dir, forward), ``forward``
        being its ``ForwardRLResult``.
      forward_rl: None: forward RL (value iteration) runs inside ``Domain.evaluate``; else a host stage after the
        batch (COPDAC-Q).
      config_dir: where the domain's YAML lives (``<config_dir>/domain/<name>.yaml``, e.g.
        ``'pkg://my_pkg.configs'``), added to Hydra's search path; None: a built-in domain whose YAML is in
        jaxal's configs/ (a plug-in without one starts from its Config's defaults).
    """

    name: str
    Config: type
    validate: Callable[[Settings], None]
    build: Callable[[Settings], Domain]
    tables: Callable[[Settings], list]
    figures: Callable | None = None
    forward_rl: Callable | None = None  # None: value iteration inside Domain.evaluate; else a host stage (COPDAC-Q)
    config_dir: str | None = None  # where domain/<name>.yaml lives (e.g. 'pkg://my_pkg.configs'): Hydra's search path
