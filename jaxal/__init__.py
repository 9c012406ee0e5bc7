"""jaxal: apprenticeship learning in an incompatible feature space, as JAX-batched experiments.

A learner recovers an expert's task from demonstrations seen only in the expert's feature space: LSCDE learns
p(y|x) from paired samples, eq. (7) gives the demonstrations' feature expectation in the agent space, REIRL
estimates a reward, and value iteration (or DPG) turns it into a policy.

The public Python API (``jaxal.fit_mapping``, ``jaxal.reirl``, ``jaxal.value_iteration``,
``jaxal.apprenticeship``, ...) lives in ``jaxal.api`` and is documented in ``docs/api.md``; ``jaxal.from_gymnasium``
(``jaxal.gym``, docs/gymnasium.md) reads a gymnasium environment's transition model; ``jaxal.run(domain,
overrides)`` (``jaxal.run_api``) runs a domain by name as the CLI does and returns ``jaxal.load_run``'s result. It
is all loaded on first use, so ``python -m jaxal`` (and a bad-config exit) does not pay for importing JAX up front.
"""

from typing import TYPE_CHECKING

from jaxal.version import __version__

# What type checkers and IDEs see (``X as X``: an explicit re-export); at run time ``__getattr__`` below loads the
# same names on first use.
if TYPE_CHECKING:
    from jaxal.api import DEFAULT_LAMBDA_GRID as DEFAULT_LAMBDA_GRID
    from jaxal.api import DEFAULT_SIGMA_GRID as DEFAULT_SIGMA_GRID
    from jaxal.api import AlignmentConfig as AlignmentConfig
    from jaxal.api import ApprenticeshipResult as ApprenticeshipResult
    from jaxal.api import CoupledMapping as CoupledMapping
    from jaxal.api import Coupling as Coupling
    from jaxal.api import Features as Features
    from jaxal.api import LinearMap as LinearMap
    from jaxal.api import LSCDEConfig as LSCDEConfig
    from jaxal.api import LSCDEMap as LSCDEMap
    from jaxal.api import MDPSolution as MDPSolution
    from jaxal.api import REIRLConfig as REIRLConfig
    from jaxal.api import REIRLResult as REIRLResult
    from jaxal.api import TabularMDP as TabularMDP
    from jaxal.api import VIConfig as VIConfig
    from jaxal.api import VisitCounts as VisitCounts
    from jaxal.api import apprenticeship as apprenticeship
    from jaxal.api import fit_coupled_mapping as fit_coupled_mapping
    from jaxal.api import fit_linear_mapping as fit_linear_mapping
    from jaxal.api import fit_mapping as fit_mapping
    from jaxal.api import grid_mdp as grid_mdp
    from jaxal.api import identity_features as identity_features
    from jaxal.api import onehot_features as onehot_features
    from jaxal.api import rbf_features as rbf_features
    from jaxal.api import reirl as reirl
    from jaxal.api import sample_trajectories as sample_trajectories
    from jaxal.api import solve as solve
    from jaxal.api import tabular_mdp as tabular_mdp
    from jaxal.api import trajectory_features as trajectory_features
    from jaxal.api import value_iteration as value_iteration
    from jaxal.artifacts import RunFileError as RunFileError
    from jaxal.artifacts import load_run as load_run
    from jaxal.gym import GymnasiumMDP as GymnasiumMDP
    from jaxal.gym import from_gymnasium as from_gymnasium
    from jaxal.run_api import run as run

_API = (  # the same names as the TYPE_CHECKING import above (tests/test_packaging.py holds them equal)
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
)

_GYM = ("GymnasiumMDP", "from_gymnasium")  # jaxal.gym: gymnasium environments as tabular learners
# A run directory read back (results.json and artifacts.npz as named arrays; docs/api.md), and its error type.
_LOADERS = ("RunFileError", "load_run")
_RUN = ("run",)  # jaxal.run_api: a domain by name from Python, as the CLI runs it (imports Hydra when called)

__all__ = ["__version__", *_API, *_GYM, *_LOADERS, *_RUN]


def __getattr__(name: str):
    if name in _API:
        from jaxal import api

        return getattr(api, name)
    if name in _GYM:
        from jaxal import gym

        return getattr(gym, name)
    if name in _LOADERS:
        from jaxal import artifacts

        return getattr(artifacts, name)
    if name in _RUN:
        from jaxal import run_api

        return getattr(run_api, name)
    raise AttributeError(f"module 'jaxal' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API) | set(_GYM) | set(_LOADERS) | set(_RUN))
