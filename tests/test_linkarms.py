"""Tests of the link-arms domain internals (paper sec. IV-B; docs/design.md 4.2)."""

from __future__ import annotations

import collections
import math

import jax
import numpy as np
import pytest

from jaxal import config
from jaxal.domains import linkarms as L

PI = np.pi


@pytest.fixture(scope="module")
def tables():
    return L.build_tables()


@pytest.fixture(scope="module")
def params():
    return L.build_params(config.load({"domain": {"name": "linkarms"}}))


# --- independent float64 reference for the conflict test ----------------------------------------------------


def _ref_segments_meet(p1, p2, q1, q2, tol=1e-6):
    """Scalar reference: solve p1 + s r = q1 + t u; else fall back to end-point-to-segment distances."""
    r = (p2[0] - p1[0], p2[1] - p1[1])
    u = (q2[0] - q1[0], q2[1] - q1[1])
    den = r[0] * u[1] - r[1] * u[0]
    w = (q1[0] - p1[0], q1[1] - p1[1])
    if abs(den) > 1e-12:
        s = (w[0] * u[1] - w[1] * u[0]) / den
        t = (w[0] * r[1] - w[1] * r[0]) / den
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            return True

    def dist(p, a, b):
        ab = (b[0] - a[0], b[1] - a[1])
        lam = ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / (ab[0] ** 2 + ab[1] ** 2)
        lam = min(1.0, max(0.0, lam))
        return math.hypot(p[0] - a[0] - lam * ab[0], p[1] - a[1] - lam * ab[1])

    return min(dist(p1, q1, q2), dist(p2, q1, q2), dist(q1, p1, p2), dist(q2, p1, p2)) <= tol


def _ref_forbidden_3(b):
    th = [k * 2 * PI / 16 for k in b]
    p0 = (0.0, 0.0)
    p1 = (math.cos(th[0]), math.sin(th[0]))
    p2 = (p1[0] + math.cos(th[1]), p1[1] + math.sin(th[1]))
    p3 = (p2[0] + math.cos(th[2]), p2[1] + math.sin(th[2]))
    fold = (b[1] - b[0]) % 16 == 8 or (b[2] - b[1]) % 16 == 8
    return fold or _ref_segments_meet(p0, p1, p2, p3)


# --- segments -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "p1, p2, q1, q2, expected",
    [
        ((0, 0), (2, 2), (0, 2), (2, 0), True),  # crossing
        ((0, 0), (1, 0), (1, 0), (1, 1), True),  # touching end point to end point
        ((0, 0), (2, 0), (1, 0), (1, 1), True),  # T: end point on the interior of the other
        ((0, 0), (1, 0), (0, 1), (1, 1), False),  # parallel, disjoint
        ((0, 0), (2, 0), (1, 0), (3, 0), True),  # collinear, overlapping
        ((0, 0), (1, 0), (0.5, 0), (0.7, 0), True),  # collinear, one inside the other
        ((0, 0), (1, 0), (2, 0), (3, 0), False),  # collinear, disjoint
        ((0, 0), (1, 0), (1.5, -1), (1.5, 1), False),  # the lines cross, the segments do not
        ((0, 0), (1, 0), (0.5, 1e-7), (0.5, 1), True),  # within the tolerance
        ((0, 0), (1, 0), (0.5, 1e-3), (0.5, 1), False),  # outside the tolerance
    ],
)
def test_segments_intersect_hand_cases(p1, p2, q1, q2, expected):
    p1, p2, q1, q2 = (np.array(v, float) for v in (p1, p2, q1, q2))
    assert bool(L.segments_intersect(p1, p2, q1, q2)) is expected
    # symmetric in the two segments and in their orientation
    assert bool(L.segments_intersect(q2, q1, p1, p2)) is expected
    assert _ref_segments_meet(p1, p2, q1, q2) is expected


def test_segments_intersect_broadcasts():
    p1 = np.zeros((3, 2))
    p2 = np.tile([[1.0, 0.0]], (3, 1))
    q1 = np.array([[0.5, -1.0], [2.0, 0.0], [1.0, 0.0]])
    q2 = np.array([[0.5, 1.0], [3.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(L.segments_intersect(p1, p2, q1, q2), [True, False, True])


# --- states, counts, forbidden set --------------------------------------------------------------------------


def test_state_index_and_bins():
    for n in (2, 3):
        s = L.all_states(n)
        assert s.shape == (16**n, n)
        np.testing.assert_array_equal(L.state_index(s), np.arange(16**n))
    assert L.state_index([1, 2, 3]) == 1 * 256 + 2 * 16 + 3
    np.testing.assert_array_equal(L.angle_to_bin([-PI / 2, PI / 4, PI / 2, 2 * PI, -1e-9]), [12, 2, 4, 0, 0])
    np.testing.assert_allclose(L.bin_to_angle([0, 4, 12]), [0, PI / 2, 3 * PI / 2])


def test_allowed_counts(tables):
    ex, ag = tables
    assert ex.allowed.size == 240
    assert ag.allowed.size == 3344
    # 2 links: only the 16 folded postures; 3 links: 496 folded, 256 more by links 1 and 3 meeting
    bad3 = L.forbidden(L.all_states(3))
    assert L.folded(L.all_states(3)).sum() == 496
    assert bad3.sum() == 752


def test_counts_do_not_depend_on_the_tolerance_scale():
    states = L.all_states(3)
    counts = {tol: int(L.forbidden(states, tol=tol).sum()) for tol in (1e-9, 1e-6, 1e-3)}
    assert set(counts.values()) == {752}, counts


def test_forbidden_matches_independent_reference():
    states = L.all_states(3)
    ours = L.forbidden(states)
    ref = np.array([_ref_forbidden_3(tuple(b)) for b in states])
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.parametrize(
    "bins, expected",
    [
        ((0, 4, 4), False),  # L shape
        ((4, 4, 4), False),  # straight up
        ((0, 4, 8), False),  # hook, tip at (0, 1), clear of link 1
        ((0, 8, 0), True),  # links 1, 2 folded
        ((0, 0, 8), True),  # links 2, 3 folded
        ((0, 4, 12), True),  # tip exactly on the end of link 1
        ((0, 6, 12), True),  # link 3 crosses link 1
        ((0, 6, 11), True),  # link 3 passes exactly through the base
        ((0, 6, 10), False),  # link 3 ends left of the base, clear of link 1
    ],
)
def test_forbidden_hand_postures(bins, expected):
    assert bool(L.forbidden(np.array(bins))) is expected


def test_expert_forbidden_is_only_the_fold():
    states = L.all_states(2)
    np.testing.assert_array_equal(L.forbidden(states), (states[:, 1] - states[:, 0]) % 16 == 8)


def test_forbidden_symmetric_under_rotation_and_reflection():
    for n in (2, 3):
        states = L.all_states(n)
        bad = L.forbidden(states)
        np.testing.assert_array_equal(bad, bad[L.state_index(states + 1)])  # rotate all links by one bin
        np.testing.assert_array_equal(bad, bad[L.state_index(-states)])  # mirror in the x axis


# --- transitions --------------------------------------------------------------------------------------------


def test_stay_actions():
    for n, stay in ((2, L.EXPERT_STAY), (3, L.AGENT_STAY)):
        d = L.action_deltas(n)
        assert d.shape == (3**n, n)
        assert stay == (4 if n == 2 else 13)
        np.testing.assert_array_equal(d[stay], 0)
        assert len({tuple(r) for r in d}) == 3**n


@pytest.mark.parametrize("n", [2, 3])
def test_raw_table_never_enters_a_forbidden_state(n):
    states = L.all_states(n)
    bad = L.forbidden(states)
    raw = L.raw_next_table(n, bad)
    assert raw.shape == (16**n, 3**n)
    assert not np.any(bad[raw[~bad]])


@pytest.mark.parametrize("n", [2, 3])
def test_raw_table_moves_are_the_intended_or_stay(n):
    states = L.all_states(n)
    raw = L.raw_next_table(n)
    stay = L.stay_action(n)
    np.testing.assert_array_equal(raw[:, stay], np.arange(16**n))
    intended = L.state_index(states[:, None, :] + L.action_deltas(n)[None])
    own = np.arange(16**n)[:, None]
    assert np.all((raw == intended) | (raw == own))
    allowed = ~L.forbidden(states)
    # most moves between allowed states go through
    assert np.mean(raw[allowed] == intended[allowed]) > 0.7


def test_swing_through_the_fold_is_blocked(tables):
    ex, ag = tables
    # expert (0, 7) -> (15, 8): bend +7 -> -7 bins; both allowed, but the move passes link 2 through link 1
    d2 = L.action_deltas(2)
    a = int(np.flatnonzero((d2 == [-1, 1]).all(1))[0])
    s = ex.full_to_allowed[L.state_index([0, 7])]
    t = ex.full_to_allowed[L.state_index([15, 8])]
    assert s >= 0 and t >= 0
    assert ex.next_state[s, a] == s
    # the same action does move where it does not cross the fold: (0, 5) -> (15, 6), bend 5 -> 7
    s5 = ex.full_to_allowed[L.state_index([0, 5])]
    assert ex.next_state[s5, a] == ex.full_to_allowed[L.state_index([15, 6])]
    # and into the fold it is blocked as a forbidden state: (0, 6) -> (15, 7), bend 6 -> 8
    s6 = ex.full_to_allowed[L.state_index([0, 6])]
    assert ex.next_state[s6, a] == s6
    # agent, at its second joint: (0, 0, 7) -> (0, 15, 8)
    d3 = L.action_deltas(3)
    a3 = int(np.flatnonzero((d3 == [0, 1, 1]).all(1))[0])  # bend 2-3 unchanged
    b3 = int(np.flatnonzero((d3 == [0, -1, 1]).all(1))[0])
    s3 = ag.full_to_allowed[L.state_index([0, 0, 7])]
    assert ag.full_to_allowed[L.state_index([0, 15, 8])] >= 0
    assert ag.next_state[s3, b3] == s3
    assert ag.next_state[s3, a3] != s3


@pytest.mark.parametrize("which", [0, 1])
def test_allowed_states_connected(tables, which):
    t = tables[which]
    nxt = t.next_state
    assert nxt.min() >= 0 and nxt.max() < t.allowed.size
    seen = np.zeros(t.allowed.size, bool)
    seen[0] = True
    queue = collections.deque([0])
    while queue:
        s = queue.popleft()
        for s2 in nxt[s]:
            if not seen[s2]:
                seen[s2] = True
                queue.append(s2)
    assert seen.all()


def test_moves_are_reversible(tables):
    # every move undoes itself (the opposite action leads back), so reachability is symmetric
    for n, t in ((2, tables[0]), (3, tables[1])):
        d = L.action_deltas(n)
        opposite = np.array([int(np.flatnonzero((d == -r).all(1))[0]) for r in d])
        s = np.arange(t.allowed.size)[:, None]
        back = t.next_state[t.next_state, opposite[None, :]]
        moved = t.next_state != s
        assert np.all(back[moved] == np.broadcast_to(s, back.shape)[moved])


# --- kinematics ---------------------------------------------------------------------------------------------


def test_kinematics_hand_postures():
    np.testing.assert_allclose(L.end_points(np.full(3, PI / 2)), [[0, 1], [0, 2], [0, 3]], atol=1e-12)
    np.testing.assert_allclose(L.end_points(np.full(3, -PI / 2)), [[0, -1], [0, -2], [0, -3]], atol=1e-12)
    np.testing.assert_allclose(L.end_points(np.array([0, PI / 2])), [[1, 0], [1, 1]], atol=1e-12)
    r = math.sqrt(0.5)
    np.testing.assert_allclose(
        L.features_from_angles(np.array([0, PI / 4, PI / 2])), [1, 0, 1 + r, r, 1 + r, 1 + r], atol=1e-12
    )
    np.testing.assert_allclose(L.features_from_bins([4, 0]), [0, 1, 1, 1], atol=1e-12)
    assert L.features_from_angles(np.zeros((5, 7, 3))).shape == (5, 7, 6)


def test_kinematics_jax_matches_numpy():
    ang = np.random.default_rng(0).uniform(-PI, PI, (10, 3))
    np.testing.assert_allclose(np.asarray(L.features_from_angles(jax.numpy.asarray(ang))),
                               L.features_from_angles(ang), atol=1e-5)


def test_angles_from_features_roundtrip():
    ang = np.random.default_rng(1).uniform(-PI + 1e-3, PI - 1e-3, (20, 3))
    np.testing.assert_allclose(L.angles_from_features(L.features_from_angles(ang)), ang, atol=1e-12)


def test_params_features_match_states(params):
    pairs = ((params.agent_states, params.agent.state_features), (params.expert_states, params.expert.state_features))
    for states, feats in pairs:
        np.testing.assert_allclose(np.asarray(feats), L.features_from_bins(np.asarray(states)), atol=1e-6)
    f = np.asarray(params.agent.state_features)
    assert not np.any(np.signbit(f) & (f == 0))  # no -0.0 to print as "-0.00" in Table IV


# --- params, pairs, goals -----------------------------------------------------------------------------------


def test_params_shapes(params):
    assert params.agent.table.shape == (3344, 27) and params.agent.table.dtype == np.int32
    assert params.expert.table.shape == (240, 9)
    assert params.agent_states.shape == (3344, 3) and params.agent.state_features.shape == (3344, 6)
    assert params.expert_states.shape == (240, 2) and params.expert.state_features.shape == (240, 4)
    assert params.pair_x.shape == (48, 4) and params.pair_y.shape == (48, 6)
    assert params.agent.state_features.dtype == np.float32
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(params))


def test_goals_and_init(params):
    es, ags = np.asarray(params.expert_states), np.asarray(params.agent_states)
    np.testing.assert_array_equal(es[np.asarray(params.expert_goal)], [[4, 4], [2, 4]])
    g = np.asarray(params.agent_goal)
    assert g[1] == -1
    np.testing.assert_array_equal(ags[g[0]], [4, 4, 4])
    np.testing.assert_allclose(np.asarray(params.agent.state_features[g[0]]), [0, 1, 0, 2, 0, 3], atol=1e-6)
    np.testing.assert_array_equal(ags[int(params.agent_init)], [12, 12, 12])
    f_init = np.asarray(params.agent.state_features[params.agent_init])
    np.testing.assert_allclose(f_init, [0, -1, 0, -2, 0, -3], atol=1e-6)
    assert L.CONDITION_HAS_TRUTH == (True, False) and len(L.CONDITION_LABELS) == 2


def test_pairs(params):
    pe, pa, post = L.basic_pair_bins()
    assert pe.shape == (48, 2) and pa.shape == (48, 3)
    # all 48 postures of each side are allowed states, and distinct
    assert not L.forbidden(pe).any() and not L.forbidden(pa).any()
    assert len({tuple(r) for r in pe}) == 48 and len({tuple(r) for r in pa}) == 48
    np.testing.assert_array_equal(np.bincount(post), [16, 16, 16])
    np.testing.assert_array_equal(np.asarray(params.pair_posture), post)
    np.testing.assert_array_equal(np.asarray(params.expert_states)[np.asarray(params.pair_expert)], pe)
    np.testing.assert_array_equal(np.asarray(params.agent_states)[np.asarray(params.pair_agent)], pa)
    x, y = np.asarray(params.pair_x, np.float64), np.asarray(params.pair_y, np.float64)
    for i in range(48):
        p, a = divmod(i, 16)
        beta = (0.0, PI / 2, -PI / 2)[p]
        base = a * 2 * PI / 16
        np.testing.assert_allclose(x[i], L.features_from_angles(np.array([base, base + beta])), atol=1e-6)
        y_ref = L.features_from_angles(np.array([base, base + beta / 2, base + beta]))
        np.testing.assert_allclose(y[i], y_ref, atol=1e-6)
    # first links coincide, and the straight posture stretches along the same direction
    np.testing.assert_allclose(x[:, :2], y[:, :2], atol=1e-6)
    np.testing.assert_allclose(y[:16, 4:] / 3, x[:16, 2:] / 2, atol=1e-6)
    # condition a's goal is one of the pairs (sec. IV-B 2)
    assert int(params.expert_goal[0]) in set(np.asarray(params.pair_expert).tolist())
    assert int(params.agent_goal[0]) in set(np.asarray(params.pair_agent).tolist())


def test_paired_samples_permutation(params):
    key = jax.random.key(0)
    x, y = L.paired_samples(params, key, 48)
    assert x.shape == (48, 4) and y.shape == (48, 6)
    rows = lambda a, b: sorted(map(tuple, np.round(np.concatenate([np.asarray(a), np.asarray(b)], 1), 5)))  # noqa: E731
    assert rows(x, y) == rows(params.pair_x, params.pair_y)
    assert not np.array_equal(np.asarray(x), np.asarray(params.pair_x))
    x2, _ = L.paired_samples(params, key, 48)
    np.testing.assert_array_equal(np.asarray(x), np.asarray(x2))
    x3, _ = L.paired_samples(params, jax.random.key(1), 48)
    assert not np.array_equal(np.asarray(x), np.asarray(x3))
    xs, ys = L.paired_samples(params, key, 10)  # a prefix of the same order
    np.testing.assert_array_equal(np.asarray(xs), np.asarray(x[:10]))
    np.testing.assert_array_equal(np.asarray(ys), np.asarray(y[:10]))
    xb, _ = L.paired_samples(params, key, 100)  # only 48 exist
    assert xb.shape == (48, 4)
    xj, yj = jax.jit(L.paired_samples, static_argnums=2)(params, key, 48)
    np.testing.assert_array_equal(np.asarray(xj), np.asarray(x))


# --- angles, figures ----------------------------------------------------------------------------------------


def test_circular_mean():
    a = np.deg2rad([350.0, 10.0])
    assert abs(L.circular_mean(a)) < 1e-12
    m = L.circular_mean(np.array([[PI / 2, 3.0], [PI / 2, -3.0]]), axis=0)
    np.testing.assert_allclose(m[0], PI / 2)
    assert abs(abs(m[1]) - PI) < 1e-12
    np.testing.assert_allclose(np.asarray(L.circular_mean(jax.numpy.asarray(a))), 0.0, atol=1e-6)
    np.testing.assert_allclose(L.wrap_angle(np.array([1.5 * PI, -1.5 * PI, 0.1])), [-PI / 2, PI / 2, 0.1])
    np.testing.assert_allclose(L.end_effector_direction(np.array([0, 1, 1, 1, 1, 2])), math.atan2(2, 1))


def test_plots_write_png(params, tmp_path):
    p3 = tmp_path / "fig3.png"
    L.plot_pairs(p3, (np.asarray(params.pair_x), np.asarray(params.pair_y)))
    p4 = tmp_path / "fig4.png"
    L.plot_postures(p4, np.array([PI / 4, PI / 2]), np.full(3, -PI / 2), np.array([0.5, 1.2, 1.8]),
                    agent_all_angles=np.random.default_rng(0).uniform(0, 2, (5, 3)))
    for p in (p3, p4):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
