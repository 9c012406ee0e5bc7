"""Float64 NumPy oracle for Relative Entropy IRL (Boularias, Kober, Peters 2011; DESIGN 3.3).

f_hat [K] is the demonstrations' discounted feature expectation, F [N, K] the discounted feature counts of N
trajectories sampled by a uniform random policy (all importance weights 1). The dual to maximise is

    g(theta) = theta . f_hat - log(mean_i exp(F_i . theta)) - eps |theta|_1
             = s(theta) - eps |theta|_1,   s(theta) = theta . f_hat - logsumexp(F theta) + log N,

solved by proximal gradient ascent with a bounded backtracking line search (the step never grows past t0).
"""

from __future__ import annotations

import numpy as np


def logsumexp(z) -> float:
    """log sum_i exp(z_i), shifted by the max so that large F theta does not overflow."""
    # Plain NumPy rather than scipy.special.logsumexp, whose array-API dispatch costs more than the sum here.
    m = z.max()
    return float(m + np.log(np.exp(z - m).sum()))


def softmax(z) -> np.ndarray:
    """exp(z_i - logsumexp(z)), the trajectory weights of the REIRL gradient."""
    e = np.exp(z - z.max())
    return e / e.sum()


def smooth_dual(theta, f_hat, F) -> float:
    """s(theta) = theta . f_hat - logsumexp(F theta) + log N, the smooth part of the REIRL dual."""
    theta = np.asarray(theta, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    return float(theta @ f_hat - logsumexp(F @ theta) + np.log(F.shape[0]))


def dual(theta, f_hat, F, epsilon) -> float:
    """g(theta) = s(theta) - eps |theta|_1, the full REIRL dual."""
    return smooth_dual(theta, f_hat, F) - epsilon * float(np.abs(theta).sum())


def smooth_grad(theta, f_hat, F) -> np.ndarray:
    """grad s(theta) = f_hat - softmax(F theta)^T F (Boularias et al. 2011, unit importance weights)."""
    F = np.asarray(F, dtype=np.float64)
    return np.asarray(f_hat, dtype=np.float64) - softmax(F @ np.asarray(theta, dtype=np.float64)) @ F


def soft_threshold(z, tau) -> np.ndarray:
    """prox of tau |.|_1: sign(z) max(|z| - tau, 0); the exact prox of the -eps |theta|_1 term."""
    return np.sign(z) * np.maximum(np.abs(z) - tau, 0.0)


def prox_grad_norm(theta, f_hat, F, epsilon, t: float = 1.0) -> float:
    """|prox_{t eps}(theta + t grad) - theta| / t, zero exactly at a maximiser of g (reported residual)."""
    theta = np.asarray(theta, dtype=np.float64)
    step = soft_threshold(theta + t * smooth_grad(theta, f_hat, F), t * epsilon)
    return float(np.linalg.norm(step - theta) / t)


def reirl(
    f_hat,
    F,
    epsilon: float,
    step_size: float = 1.0,
    n_iters: int = 1000,
    max_backtracks: int = 12,
    return_info: bool = False,
):
    """Maximise the REIRL dual by proximal gradient ascent from theta_0 = 0 (DESIGN 3.3).

    Each iteration tries t = step_size, step_size/2, ..., step_size/2^max_backtracks and takes the first prox
    step theta+ = soft_threshold(theta + t grad, t eps) that satisfies the sufficient condition of the
    smooth part,
        s(theta+) >= s(theta) + grad . (theta+ - theta) - |theta+ - theta|^2 / (2 t);
    if none does, the step at the smallest t is taken. With return_info, also returns a dict with the final
    prox-gradient norm (at t = step_size), |theta|, the number of iterations that hit the backtracking limit
    and the argmax of theta at every iteration (to judge whether g_hat was stable over the last half).
    """
    f_hat = np.asarray(f_hat, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    log_n = np.log(F.shape[0])
    theta = np.zeros(F.shape[1])
    z = F @ theta  # carried over from the accepted candidate: one matrix-vector product per trial step
    n_exhausted = 0
    argmax_trace = np.empty(n_iters, dtype=np.int64)
    for it in range(n_iters):
        s0 = theta @ f_hat - logsumexp(z) + log_n
        g = f_hat - softmax(z) @ F
        t = step_size
        for j in range(max_backtracks + 1):
            cand = soft_threshold(theta + t * g, t * epsilon)
            z_cand = F @ cand
            d = cand - theta
            if cand @ f_hat - logsumexp(z_cand) + log_n >= s0 + g @ d - (d @ d) / (2.0 * t):
                break
            if j < max_backtracks:
                t *= 0.5
        else:
            n_exhausted += 1
        theta, z = cand, z_cand
        argmax_trace[it] = int(np.argmax(theta))
    if not return_info:
        return theta
    info = dict(
        prox_grad_norm=prox_grad_norm(theta, f_hat, F, epsilon, step_size),
        theta_norm=float(np.linalg.norm(theta)),
        n_backtrack_exhausted=n_exhausted,
        argmax_trace=argmax_trace,
    )
    return theta, info
