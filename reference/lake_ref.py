"""Float64 NumPy oracle for a stochastic tabular MDP read from gymnasium's ``env.unwrapped.P`` (FrozenLake): value
iteration, exact policy evaluation and the probability of reaching a goal, on dense transition matrices.

Rewards are per state and received in the current state (as in mdp_ref): V = R + gamma max_a P_a V.
"""

from __future__ import annotations

import numpy as np


def transitions(env) -> np.ndarray:
    """Dense P [A, S, S] from gymnasium's ``P[s][a] = [(prob, next, reward, terminated), ...]`` (duplicate successors
    summed; a terminating transition leads into its state as listed, which FrozenLake makes a self-loop)."""
    table = env.unwrapped.P
    n_states, n_actions = len(table), len(table[0])
    P = np.zeros((n_actions, n_states, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            for prob, nxt, _reward, _done in table[s][a]:
                P[a, s, int(nxt)] += prob
    return P


def start_distribution(env) -> np.ndarray:
    """d_0 [S]: uniform over the map's start cells ``S``."""
    desc = np.asarray(env.unwrapped.desc).reshape(-1)
    start = (desc == b"S").astype(np.float64)
    return start / start.sum()


def absorbing(P, states) -> np.ndarray:
    """P with the rows of ``states`` (indices or a mask) made self-loops of probability 1 under every action."""
    P = np.array(P, dtype=np.float64)
    mask = np.zeros(P.shape[1], bool)
    mask[np.asarray(states)] = True
    idx = np.flatnonzero(mask)
    P[:, idx, :] = 0.0
    P[:, idx, idx] = 1.0
    return P


def value_iteration(P, reward, gamma: float, n_sweeps: int, tol: float = 0.0):
    """V <- R + gamma max_a P_a V from V = 0 for n_sweeps sweeps, or until the first sweep whose residual
    max |V_n - V_n-1| is at most tol max |V_n| when tol > 0 -> (V, last residual, sweeps run)."""
    V = np.zeros(P.shape[1])
    r = np.asarray(reward, dtype=np.float64)
    residual, sweeps = np.inf, 0
    while sweeps < int(n_sweeps):
        V_new = r + gamma * (P @ V).max(axis=0)
        residual = float(np.abs(V_new - V).max())
        V, sweeps = V_new, sweeps + 1
        if tol > 0 and residual <= tol * np.abs(V).max():
            break
    return V, residual, sweeps


def evaluate_policy(P, policy, reward, gamma: float) -> np.ndarray:
    """Exact V^pi from (I - gamma P_pi) V = R for a deterministic policy [S]."""
    S = P.shape[1]
    P_pi = P[np.asarray(policy), np.arange(S), :]
    return np.linalg.solve(np.eye(S) - gamma * P_pi, np.asarray(reward, dtype=np.float64))


def reach_goal_values(P, goal: int, gamma: float, n_sweeps: int) -> np.ndarray:
    """V of "reach goal": reward 1 in the goal, the goal absorbing, n_sweeps of value iteration."""
    r = np.zeros(P.shape[1])
    r[int(goal)] = 1.0
    return value_iteration(absorbing(P, [int(goal)]), r, gamma, n_sweeps)[0]


def success_probability(P, policy, start, goal: int, n_steps: int) -> float:
    """P(the goal is visited within n_steps steps) following a deterministic policy from the start distribution."""
    S = P.shape[1]
    P_pi = absorbing(P, [int(goal)])[np.asarray(policy), np.arange(S), :]
    d = np.asarray(start, dtype=np.float64)
    for _ in range(int(n_steps)):
        d = d @ P_pi
    return float(d[int(goal)])
