"""Float64 NumPy oracle for Relative Entropy IRL (Boularias, Kober, Peters 2011; docs/design.md 3.3).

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


STOP_REASONS = ("cap", "gradient", "direction")


def reirl(
    f_hat,
    F,
    epsilon: float,
    step_size: float = 1.0,
    n_iters: int = 1000,
    max_backtracks: int = 12,
    return_info: bool = False,
    tol: float = 0.0,
    direction_tol: float = 0.0,
    window: int = 25,
    accelerate: bool = False,
):
    """Maximise the REIRL dual by (accelerated) proximal gradient ascent from theta_0 = 0 (docs/design.md 3.3).

    Each iteration tries t = step_size, step_size/2, ..., step_size/2^max_backtracks from the point y and takes
    the first prox step theta+ = soft_threshold(y + t grad(y), t eps) that satisfies the sufficient condition of
    the smooth part,
        s(theta+) >= s(y) + grad(y) . (theta+ - y) - |theta+ - y|^2 / (2 t);
    if none does, the step at the smallest t is taken. Plain proximal gradient has y = theta; accelerate=True is
    FISTA (Beck and Teboulle 2009), y = theta + (m_k - 1) / m_(k+1) (theta - theta_prev) with
    m_(k+1) = (1 + sqrt(1 + 4 m_k^2)) / 2, and the momentum restarts (m = 1, theta_prev = theta) whenever the full
    dual g went down (O'Donoghue and Candes 2015).

    Stops after n_iters iterations, or at the first iteration where |theta+ - y| / t <= tol |f_hat| ("gradient";
    in float64 the kernel's rounding floor sqrt(2 r / t), r ~ 16 eps |s|, is ~1e-7 and below every tolerance here),
    or where, at a multiple of ``window`` iterations (from the second on), theta / |theta| differs by at most
    direction_tol from its value at the previous multiple ("direction"); a tolerance of 0 switches its rule off.

    With return_info, also returns a dict with the final prox-gradient norm (at the last accepted t, and at
    t = step_size), |theta|, the iterations used, the stop reason, the number of iterations that hit the
    backtracking limit and the argmax of theta at every iteration.
    """
    f_hat = np.asarray(f_hat, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    log_n = np.log(F.shape[0])
    theta = np.zeros(F.shape[1])
    theta_prev = theta.copy()
    m = 1.0
    grad_tol = tol * np.linalg.norm(f_hat)
    u_window = np.zeros_like(theta)
    n_exhausted = 0
    argmax_trace = []
    candidates = []  # line-search candidates evaluated at each iteration (the accepted one's 1-based index)
    reason, t = "cap", step_size

    def g_of(th):
        return dual(th, f_hat, F, epsilon)

    for it in range(1, n_iters + 1):
        if accelerate:
            m_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * m * m))
            y = theta + (m - 1.0) / m_next * (theta - theta_prev)
            m = m_next
        else:
            y = theta
        z = F @ y
        s0 = y @ f_hat - logsumexp(z) + log_n
        g = f_hat - softmax(z) @ F
        t = step_size
        for j in range(max_backtracks + 1):
            cand = soft_threshold(y + t * g, t * epsilon)
            d = cand - y
            if cand @ f_hat - logsumexp(F @ cand) + log_n >= s0 + g @ d - (d @ d) / (2.0 * t):
                break
            if j < max_backtracks:
                t *= 0.5
        else:
            n_exhausted += 1
        candidates.append(j + 1)
        gmap = float(np.linalg.norm(cand - y) / t)
        if g_of(cand) < g_of(theta):
            m, theta_prev = 1.0, cand
        else:
            theta_prev = theta
        theta = cand
        argmax_trace.append(int(np.argmax(theta)))
        norm = np.linalg.norm(theta)
        u = theta / norm if norm > 0 else theta
        if tol > 0 and gmap <= grad_tol:
            reason = "gradient"
            break
        if it % window == 0:
            if direction_tol > 0 and it >= 2 * window and np.linalg.norm(u - u_window) <= direction_tol:
                reason = "direction"
                break
            u_window = u
    if not return_info:
        return theta
    info = dict(
        prox_grad_norm=prox_grad_norm(theta, f_hat, F, epsilon, step_size),
        prox_grad_norm_last_step=prox_grad_norm(theta, f_hat, F, epsilon, t),
        theta_norm=float(np.linalg.norm(theta)),
        n_iters=it,
        stop_reason=reason,
        n_backtrack_exhausted=n_exhausted,
        argmax_trace=np.asarray(argmax_trace, dtype=np.int64),
        step=t,  # the step accepted at the last iteration
        candidates=np.asarray(candidates, dtype=np.int64),
    )
    return theta, info
