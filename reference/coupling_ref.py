"""The fused Gromov-Wasserstein objective of ``jaxal.core.coupling`` in float64 NumPy, written term by term.

    GW(P) + alpha <M, P> = sum_{i,k,j,l} (Cx_ik - Cy_jl)^2 P_ij P_kl + alpha sum_ij M_ij P_ij

with Cx, Cy each space's squared Euclidean distances over their weighted mean and M the anchor term (the
squared difference of the samples' normalised distance profiles to the anchors, averaged over the anchors):
the literal quadruple sum, for small problems, with no expansion shared with the kernel.
"""

from __future__ import annotations

import itertools

import numpy as np


def sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.array([[np.sum((ai - bj) ** 2) for bj in b] for ai in a])


def normalised(d: np.ndarray, wa: np.ndarray, wb: np.ndarray) -> np.ndarray:
    w = np.outer(wa, wb)
    mean = np.sum(w * d) / np.sum(w)
    return d / mean if mean > 0 else d


def costs(x_u, y_u, a, b, x_c, y_c):
    """(Cx, Cy, M) of the problem, with the marginals a, b normalised to sum to 1."""
    a, b = np.asarray(a, np.float64) / np.sum(a), np.asarray(b, np.float64) / np.sum(b)
    cx = normalised(sq_dists(x_u, x_u), a, a)
    cy = normalised(sq_dists(y_u, y_u), b, b)
    n_c = len(x_c)
    if n_c == 0:
        return cx, cy, np.zeros((len(x_u), len(y_u)))
    ones = np.ones(n_c)
    px = normalised(sq_dists(x_u, x_c), a, ones)
    py = normalised(sq_dists(y_u, y_c), b, ones)
    m = np.array([[np.mean((px[i] - py[j]) ** 2) for j in range(len(y_u))] for i in range(len(x_u))])
    return cx, cy, m


def fused_objective(cx, cy, m, plan, alpha: float) -> float:
    """The literal quadruple sum plus the linear term, at ``plan`` (any scale: it is used as given)."""
    plan = np.asarray(plan, np.float64)
    n, k = plan.shape
    gw = 0.0
    for i, j, p, q in itertools.product(range(n), range(k), range(n), range(k)):
        gw += (cx[i, p] - cy[j, q]) ** 2 * plan[i, j] * plan[p, q]
    return gw + alpha * float(np.sum(m * plan))


def best_permutation(cx, cy, m, alpha: float) -> tuple[tuple[int, ...], float]:
    """The permutation sigma (x_i -> y_sigma(i)) of least fused objective among all n! (uniform weights)."""
    n = cx.shape[0]
    best = None
    for perm in itertools.permutations(range(n)):
        plan = np.zeros((n, n))
        plan[np.arange(n), perm] = 1.0 / n
        value = fused_objective(cx, cy, m, plan, alpha)
        if best is None or value < best[1]:
            best = (perm, value)
    assert best is not None
    return best
