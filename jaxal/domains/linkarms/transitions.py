"""The arms' MDPs over allowed states (paper sec. IV-B): the next-state table of every move, re-indexed onto
the allowed states, built once in NumPy (docs/design.md 4.2).

The MDP tables use only allowed states, re-indexed 0..S_allowed-1 in increasing full index; a move into a
forbidden state, or one swinging a joint through the fold, leaves the arm where it is.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from jaxal.domains.linkarms.geometry import (
    AGENT_LINKS,
    EXPERT_LINKS,
    FOLD_BINS,
    N_BINS,
    action_deltas,
    all_states,
    angle_to_bin,
    features_from_bins,
    forbidden,
    state_index,
)


def _swings_through_fold(bins, new_bins) -> np.ndarray:
    # A relative bend of +7 -> -7 bins (7 <-> 9 mod 16) skips the forbidden fold at 8 in one step, which would
    # pass two adjacent links through each other although both end states are allowed.
    rel_old = np.mod(np.diff(bins, axis=-1), N_BINS)
    rel_new = np.mod(np.diff(new_bins, axis=-1), N_BINS)
    lo, hi = FOLD_BINS - 1, FOLD_BINS + 1
    return np.any(((rel_old == lo) & (rel_new == hi)) | ((rel_old == hi) & (rel_new == lo)), axis=-1)


def raw_next_table(n_links: int, forbidden_mask: np.ndarray | None = None) -> np.ndarray:
    """Next full-state index for every full state and action, int64 [16^n, 3^n] (sec. IV-B moves).

    A move into a forbidden state, or one swinging a joint through the fold, leaves the arm where it is.
    Rows of forbidden states are self-loops (they are dropped when re-indexing).
    """
    if forbidden_mask is None:
        forbidden_mask = forbidden(all_states(n_links))
    states = all_states(n_links)  # [S, n]
    new_bins = np.mod(states[:, None, :] + action_deltas(n_links)[None, :, :], N_BINS)  # [S, A, n]
    new_idx = state_index(new_bins)
    blocked = forbidden_mask[new_idx] | _swings_through_fold(states[:, None, :], new_bins)
    blocked |= forbidden_mask[:, None]
    own = np.arange(states.shape[0])[:, None]
    return np.where(blocked, own, new_idx)


class ArmTables(NamedTuple):
    """Allowed-state MDP of one arm (NumPy, build time)."""

    allowed: np.ndarray  # [S_allowed] int64, full index of each allowed state (increasing)
    full_to_allowed: np.ndarray  # [16^n] int64, allowed index of each full state, -1 if forbidden
    states: np.ndarray  # [S_allowed, n] int64 bins
    features: np.ndarray  # [S_allowed, 2n] float64
    next_state: np.ndarray  # [S_allowed, 3^n] int64, allowed indices


def arm_tables(n_links: int) -> ArmTables:
    """Forbidden set, raw table and its re-indexing onto allowed states, for an arm of ``n_links`` links."""
    states = all_states(n_links)
    bad = forbidden(states)
    raw = raw_next_table(n_links, bad)
    allowed = np.flatnonzero(~bad)
    full_to_allowed = np.full(states.shape[0], -1, dtype=np.int64)
    full_to_allowed[allowed] = np.arange(allowed.size)
    nxt = full_to_allowed[raw[allowed]]
    return ArmTables(allowed, full_to_allowed, states[allowed], features_from_bins(states[allowed]), nxt)


@functools.cache
def build_tables() -> tuple[ArmTables, ArmTables]:
    """(expert tables, agent tables) in NumPy float64 / int64, built once."""
    return arm_tables(EXPERT_LINKS), arm_tables(AGENT_LINKS)


def allowed_index(tables: ArmTables, angles) -> int:
    """Allowed index of the posture with absolute link angles ``angles`` (radians); a forbidden one raises."""
    idx = int(tables.full_to_allowed[state_index(angle_to_bin(angles))])
    if idx < 0:
        raise ValueError(f"posture {angles} is a forbidden state")
    return idx
