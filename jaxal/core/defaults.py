"""The defaults and choice lists of Algorithm 1's stages, defined once (no JAX import, so the config reads them
at start-up without starting JAX).

The stages' configs (``lscde_config``, ``reirl_config``, ``irl_config``, ``vi_config``), the public API and the
stages themselves (``lscde``, ``mapping``, ``features``, ``pipeline``) all read these.
"""

from __future__ import annotations

import numpy as np

from jaxal.core import methods

# The paper's cross-validation grids (docs/design.md 3.1), in the units the fit works in.
SIGMA_GRID = tuple(float(v) for v in np.logspace(-1.5, 1.5, 9))
LAMBDA_GRID = tuple(float(v) for v in np.logspace(-3, 1, 9))
# The per-dimension width search (``lscde.refine_per_dim``): passes over the coordinates, its first step and its
# tolerance in decades of the width, and the scales' bounds (multiples
# of the shared optimum's sigma).
PER_DIM_PASSES = 6
PER_DIM_STEP = 0.5
PER_DIM_TOL = 0.05
PER_DIM_SCALE_RANGE = (0.1, 1e4)
OFF_SPREADS = 100.0  # a width of at least this many sd of the samples on its dimension switches the dimension off
# A move of the search must lower the CV score by this fraction of max(1, |score|): where the score is flat (a width
# far beyond the data's spread, say) rounding alone would otherwise decide, differently in float32 and float64.
PER_DIM_MIN_DECREASE = 1e-4

# The methods of the paper's tables (sec. IV-C), in their row order (``jaxal.core.methods``).
METHODS = methods.NAMES
DEFAULT_METHODS = methods.DEFAULT  # experiment.methods when unset: the paper's rows
EXPECTATIONS = ("mean", "density")  # psi_hat(x): psi(E[y|x]) (eq. 7) or E_{p(y|x)} psi(y) (docs/design.md 3.2)
FEATURE_KINDS = ("onehot", "identity", "rbf")  # reward features psi (docs/design.md 3.2)
LSCDE_SCORES = ("nll", "squared")  # held-out score of the cross-validation
BANDWIDTHS = ("shared", "per_dim")  # eq. 5's one sigma, or a width per dimension
SOLVERS = ("reirl", "mce")  # reward estimators (Algorithm 1, line 5): REIRL (sec. III-D), MCE IRL (docs/design.md 3.7)
SOLVER_SUFFIX = {"reirl": "", "mce": " [MCE]"}  # what a solver's rows add to the method names in the tables
MCE_OPTIMIZERS = ("fista", "sgd", "adam")
MCE_PENALTIES = ("l1", "l2", "none")
SCALE_RANGE = (1e-6, 1e6)  # bounds of per_dim_scale_range; the widths stay in the sigma range (clipped)
# Ranges of the user-set reals that become float32 arrays (docs/reference.md, "Bad input"): beyond them the
# kernels are already all 0 or all 1 (sigma), the ridge is below or above float32 resolution (lambda), or the value
# itself is not representable in float32.
SIGMA_RANGE = (1e-6, 1e6)
LAMBDA_RANGE = (1e-12, 1e12)
FLOAT32_SAFE = 1e30  # the largest step size or margin accepted (float32 overflows at 3.4e38)
