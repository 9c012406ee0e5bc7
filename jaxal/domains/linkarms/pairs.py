"""The paired samples of Fig. 3 (paper sec. IV-B): three basic postures, each rotated through the 16 base angles,
expert and agent side by side (docs/linkarms.md gives the reasons for the correspondence); and unpaired draws of
the same postures, one space at a time, for a coupled method (docs/alignment.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.domains.linkarms.geometry import N_BINS

if TYPE_CHECKING:  # the params import this module's pair postures
    from jaxal.domains.linkarms.params import ArmsParams

# Fig. 3: expert relative bend beta of the three basic postures, in bins (0, +pi/2, -pi/2); the agent spreads
# beta as beta/2 over each of its two joints.
BASIC_BENDS = (0, N_BINS // 4, -(N_BINS // 4))
N_PAIRS = len(BASIC_BENDS) * N_BINS  # 48


def basic_pair_bins() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bins of the 48 paired postures (Fig. 3), posture-major: pair p * 16 + a has base angle a.

    Expert (a, a + beta), agent (a, a + beta / 2, a + beta) for beta in ``BASIC_BENDS``.
    Returns (expert bins [48, 2], agent bins [48, 3], posture [48]).
    """
    expert, agent, posture = [], [], []
    for p, beta in enumerate(BASIC_BENDS):
        for a in range(N_BINS):
            expert.append((a, a + beta))
            agent.append((a, a + beta // 2, a + beta))
            posture.append(p)
    return np.mod(expert, N_BINS), np.mod(agent, N_BINS), np.asarray(posture)


def paired_samples(params: ArmsParams, key: jax.Array, n_max: int) -> tuple[jax.Array, jax.Array]:
    """The 48 paired samples (x^c [n, 4], y^c [n, 6]) of Fig. 3, in a random order given by ``key``.

    A random permutation, so any prefix is a random subset without replacement. There are only 48 pairs:
    ``n_max`` (a static Python int) truncates to the first ``min(n_max, 48)``; beyond 48 it is ignored.
    """
    n = min(int(n_max), params.pair_x.shape[0])
    perm = jax.random.permutation(key, jnp.arange(params.pair_x.shape[0], dtype=jnp.int32))[:n]
    return params.pair_x[perm], params.pair_y[perm]


def unpaired_samples(params: ArmsParams, k_x: jax.Array, k_y: jax.Array, m: int) -> tuple[jax.Array, jax.Array]:
    """m expert samples x_u [m, 4] and m agent samples y_u [m, 6] for the coupling (``Domain.unpaired_samples``,
    docs/alignment.md "On the other domains").

    Each side is drawn from the marginal of ``paired_samples`` in its own space: uniformly, with replacement, among
    the 48 postures of Fig. 3 (expert side with ``k_x``, agent side with ``k_y``). The two index draws are
    independent, so no expert sample knows its counterpart; the features are the end points the mapping uses.
    """
    n = params.pair_x.shape[0]
    ix = jax.random.randint(k_x, (m,), 0, n, jnp.int32)
    iy = jax.random.randint(k_y, (m,), 0, n, jnp.int32)
    return params.pair_x[ix], params.pair_y[iy]
