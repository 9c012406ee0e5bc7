"""jaxal: apprenticeship learning in an incompatible feature space, as JAX-batched experiments.

A learner recovers an expert's task from demonstrations seen only in the expert's feature space: LSCDE learns
p(y|x) from paired samples, eq. (7) gives the demonstrations' feature expectation in the agent space, REIRL
estimates a reward, and value iteration (or DPG) turns it into a policy.

The public Python API (``jaxal.fit_mapping``, ``jaxal.reirl``, ``jaxal.value_iteration``,
``jaxal.apprenticeship``, ...) lives in ``jaxal.api`` and is documented in ``docs/api.md``. It is loaded on
first use, so ``python -m jaxal`` (and a bad-config exit) does not pay for importing JAX up front.
"""

__version__ = "0.1.0"

_API = (
    "DEFAULT_LAMBDA_GRID",
    "DEFAULT_SCALE_GRID",
    "DEFAULT_SIGMA_GRID",
    "ApprenticeshipResult",
    "Features",
    "LSCDEMap",
    "LinearMap",
    "MDPSolution",
    "REIRLResult",
    "TabularMDP",
    "VisitCounts",
    "apprenticeship",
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
)

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from jaxal import api

        return getattr(api, name)
    raise AttributeError(f"module 'jaxal' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
