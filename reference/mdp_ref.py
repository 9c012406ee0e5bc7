"""Float64 NumPy oracle for deterministic tabular MDPs and the policy-loss metrics (docs/design.md 3.4-3.5).

An MDP is a next-state table next_state [S, A] (int); rewards are per state and received in the current state,
so V(s) = R(s) + gamma max_a V(next_state[s, a]) and the greedy action only depends on V at the successors.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def grid_actions(d: int) -> np.ndarray:
    """The 3^d moves {-1, 0, 1}^d in itertools.product order, [A, d]."""
    return np.array(list(itertools.product([-1, 0, 1], repeat=d)), dtype=np.int64)


def grid_coords(shape) -> np.ndarray:
    """Coordinates (1..n per axis) of every state in C order, [S, d]: the grid features (sec. IV-A)."""
    idx = np.indices(tuple(shape)).reshape(len(shape), -1).T
    return idx + 1


def grid_index(shape, coords) -> np.ndarray:
    """State index (C order) of 1-based coordinates [..., d]."""
    c = np.asarray(coords, dtype=np.int64) - 1
    return np.ravel_multi_index(tuple(np.moveaxis(c, -1, 0)), tuple(shape))


def grid_next_state(shape) -> tuple[np.ndarray, int]:
    """Deterministic grid world: next_state [S, A] with moves in {-1,0,1}^d clipped at the border, and the
    index of the all-stay action (sec. IV-A; docs/design.md 4.1).
    """
    shape = tuple(int(n) for n in shape)
    acts = grid_actions(len(shape))
    coords = grid_coords(shape)
    nxt = np.clip(coords[:, None, :] + acts[None, :, :], 1, np.array(shape))
    stay = int(np.flatnonzero((acts == 0).all(axis=1))[0])
    return grid_index(shape, nxt), stay


def value_iteration(next_state, reward, gamma: float, n_sweeps: int, return_residual: bool = False, tol: float = 0.0,
                    return_sweeps: bool = False):
    """V <- R + gamma max_a V[next_state] from V = 0 for n_sweeps sweeps, or until the first sweep whose residual
    max |V_n - V_{n-1}| is at most tol max |V_n| when tol > 0 (docs/design.md 3.4).

    With return_residual, also returns the last sweep's residual; with return_sweeps, the number of sweeps run.
    """
    next_state = np.asarray(next_state)
    reward = np.asarray(reward, dtype=np.float64)
    V = np.zeros(next_state.shape[0])
    res = np.inf
    sweeps = 0
    while sweeps < n_sweeps:
        V_new = reward + gamma * V[next_state].max(axis=1)
        res = float(np.abs(V_new - V).max())
        V = V_new
        sweeps += 1
        if tol > 0 and res <= tol * np.abs(V).max():
            break
    out = (V,) + ((res,) if return_residual else ()) + ((sweeps,) if return_sweeps else ())
    return out if len(out) > 1 else V


def tied_actions(next_state, V, rtol: float = 1e-5) -> np.ndarray:
    """Boolean [S, A]: actions whose successor value lies within rtol (relative to the best) of the best."""
    q = np.asarray(V, dtype=np.float64)[np.asarray(next_state)]
    best = q.max(axis=1, keepdims=True)
    return q >= best - rtol * np.abs(best)


def greedy_policy(next_state, V, stay_action: int, rtol: float = 1e-5) -> np.ndarray:
    """argmax_a V[next_state[s, a]], deterministic ties: the stay action wins, then the lowest index
    (docs/design.md 3.4).

    Stay first because under a constant or flat reward any other tie-break keeps the agent moving.
    """
    tied = tied_actions(next_state, V, rtol)
    pi = np.argmax(tied, axis=1)  # first True, i.e. the lowest tied index
    return np.where(tied[:, stay_action], stay_action, pi)


def sample_tied_action(rng: np.random.Generator, tied_row) -> int:
    """Uniform choice among the tied actions of one state (the expert's tie-breaking, docs/design.md 3.4)."""
    return int(rng.choice(np.flatnonzero(tied_row)))


def evaluate_policy(next_state, policy, reward, gamma: float) -> np.ndarray:
    """Exact V^pi from (I - gamma P_pi) V = R, with P_pi the sparse 0/1 matrix of the deterministic policy."""
    next_state = np.asarray(next_state)
    S = next_state.shape[0]
    succ = next_state[np.arange(S), np.asarray(policy)]
    P = sp.csr_matrix((np.ones(S), (np.arange(S), succ)), shape=(S, S))
    A = (sp.identity(S, format="csc") - gamma * P).tocsc()
    return spla.spsolve(A, np.asarray(reward, dtype=np.float64))


def onehot_reward(S: int, goal: int) -> np.ndarray:
    r = np.zeros(S)
    r[int(goal)] = 1.0
    return r


def normalised_optimal_value(next_state, goal: int, gamma: float, n_sweeps: int) -> np.ndarray:
    """Vbar_g = V_g / max_s V_g, V_g the optimal value with reward 1 at state g (docs/design.md 3.5)."""
    S = np.asarray(next_state).shape[0]
    V = value_iteration(next_state, onehot_reward(S, goal), gamma, n_sweeps)
    return V / V.max()


def policy_loss(
    next_state, goal: int, goal_hat, gamma: float, n_sweeps: int, cache: dict | None = None
) -> float:
    """The paper's policy loss (sec. IV-A 2; docs/design.md 3.5): L = mean_s |Vbar_g(s) - Vbar_ghat(s)|.

    V_g is the optimal value with reward 1 at state g, Vbar = V / max_s V. goal_hat may be a list of states
    that tie for the maximum of R_hat; L is then the mean of L over them (a uniform tie-break's expected
    loss). Not in units of 1e-2. cache, if given, is a dict {state: Vbar} reused across calls with the same
    MDP, gamma and n_sweeps (a constant reward ties all states, which would otherwise cost one value iteration
    each).
    """

    def vbar(g):
        g = int(g)
        if cache is None:
            return normalised_optimal_value(next_state, g, gamma, n_sweeps)
        if g not in cache:
            cache[g] = normalised_optimal_value(next_state, g, gamma, n_sweeps)
        return cache[g]

    v_true = vbar(goal)
    hats = np.atleast_1d(np.asarray(goal_hat, dtype=np.int64))
    return float(np.mean([np.abs(v_true - vbar(g)).mean() for g in hats]))


def policy_loss_classic(
    next_state, goal: int, reward_hat, stay_action: int, gamma: float, n_sweeps: int
) -> float:
    """Classical policy loss (Ramachandran & Amir; docs/design.md 3.5): mean_s |V*(s) - V^pi_hat(s)| / max_s V*(s).

    V* and V^pi_hat are both under the true reward (1 at goal); pi_hat is greedy (stay-first ties) for the
    optimal value of reward_hat.
    """
    S = np.asarray(next_state).shape[0]
    r_true = onehot_reward(S, goal)
    v_star = value_iteration(next_state, r_true, gamma, n_sweeps)
    v_hat = value_iteration(next_state, np.asarray(reward_hat, dtype=np.float64), gamma, n_sweeps)
    pi_hat = greedy_policy(next_state, v_hat, stay_action)
    v_pi = evaluate_policy(next_state, pi_hat, r_true, gamma)
    return float(np.abs(v_star - v_pi).mean() / v_star.max())


def grid_value_closed_form(shape, goal, gamma: float) -> np.ndarray:
    """Optimal value on the king-move grid with reward 1 at goal: V(s) = gamma^chebyshev(s, g) / (1 - gamma).

    Each move changes every coordinate by up to 1, so the goal is reached in chebyshev(s, g) steps and then
    collected forever. goal is a state index or a 1-based coordinate tuple.
    """
    coords = grid_coords(shape)
    g = np.asarray(goal)
    g_coords = coords[int(g)] if g.ndim == 0 else g
    d = np.abs(coords - g_coords[None, :]).max(axis=1)
    return gamma**d / (1.0 - gamma)


def mdptoolbox_check(shape=(15, 15), goal=(7, 7), gamma: float = 0.98, n_sweeps: int = 1000) -> dict:
    """Compare value_iteration with pymdptoolbox's ValueIteration on a grid (docs/design.md 6, peer check).

    pymdptoolbox 4.0b3 maximises R[s, a] + gamma P[a] V. Found on the 15x15 grid: its span stopping rule
    (span(V_n - V_{n-1}) < eps (1 - gamma) / gamma) fires as soon as the value wave has reached every state (9
    sweeps for the goal (7, 7)), because from then on V_n - V_{n-1} = gamma^(n-1) is the same everywhere;
    raising max_iter or lowering epsilon does not change that (the span is exactly 0). Its V is therefore the
    converged V minus a constant, and its policy is optimal. So this checks (a) its policy, evaluated exactly,
    has our optimal value, (b) each of its actions is among our tied optimal actions, (c) V_ours - V_toolbox
    is constant. Returns a dict of the discrepancies and the toolbox's sweep count.
    """
    import warnings

    import mdptoolbox.mdp

    next_state, _ = grid_next_state(shape)
    S, A = next_state.shape
    r = onehot_reward(S, grid_index(shape, goal))
    P = [sp.csr_matrix((np.ones(S), (np.arange(S), next_state[:, a])), shape=(S, S)) for a in range(A)]
    R = np.repeat(r[:, None], A, axis=1)
    with warnings.catch_warnings():
        # Its input check compares sparse matrices with 0, which SciPy warns about; harmless.
        warnings.simplefilter("ignore")
        vi = mdptoolbox.mdp.ValueIteration(P, R, gamma, epsilon=1e-12, max_iter=100000)
        vi.run()
    pi_tb = np.asarray(vi.policy)
    V_tb = np.asarray(vi.V)
    V = value_iteration(next_state, r, gamma, n_sweeps)
    V_pi_tb = evaluate_policy(next_state, pi_tb, r, gamma)
    tied = tied_actions(next_state, V)
    diff = V - V_tb
    return dict(
        value_of_policy_err=float(np.abs(V_pi_tb - V).max()),
        policy_in_tied_set=bool(tied[np.arange(S), pi_tb].all()),
        shift_span=float(diff.max() - diff.min()),
        toolbox_iters=int(vi.iter),
    )


def follow_policy(next_state, policy, starts, n_steps: int) -> np.ndarray:
    """The states reached after n_steps steps of a deterministic policy [S] from each of starts [...]."""
    succ = np.asarray(next_state)[np.arange(np.asarray(next_state).shape[0]), np.asarray(policy)]
    s = np.asarray(starts, dtype=np.int64)
    for _ in range(int(n_steps)):
        s = succ[s]
    return s


def argmax_ties(reward, rtol: float) -> np.ndarray:
    """Boolean [S]: states whose reward lies within rtol max |R| of the maximum (all states for a constant one)."""
    r = np.asarray(reward, dtype=np.float64)
    scale = max(float(np.abs(r).max()), 1e-30)
    return r >= r.max() - rtol * scale
