"""The optimal-transport coupling of unpaired samples (jaxal/core/coupling.py; docs/alignment.md): closed forms
(identical sets, a known permutation, the marginals), the fused objective against a float64 quadruple sum and a
brute force over permutations (reference/coupling_ref.py), the pairs read off a plan, and bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import coupling
from jaxal.errors import ConfigError
from reference import coupling_ref

STATIC = coupling.CouplingStatic()


def hyper(epsilon=0.01, alpha=1.0):
    return coupling.CouplingHyper(jnp.float32(epsilon), jnp.float32(alpha))


def points(seed: int, n: int, d: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 4.0, (n, d)).astype(np.float32)


def no_anchors(d: int):
    return np.zeros((0, d), np.float32), np.zeros((0,), np.float32)


def test_coupling__identical_sets_give_the_identity_plan_within_the_entropic_bound():
    # Plain GW (no anchors) of a generic point set with itself: the identity has GW = 0, the optimum. Linearised at
    # P = I/n, GW's cost is C_ij = (1/n) |Cx_i - Cx_j|^2 (rows of the normalised distance matrix), 0 on the
    # diagonal and >= delta off it. The entropic plan of a symmetric cost is symmetric, and its cyclic ratio
    # P_ii P_jj / P_ij^2 = exp(2 C_ij / eps) gives P_ij <= (1/n) exp(-delta / eps): each row's off-diagonal mass
    # is at most (n - 1) exp(-delta / eps) of its own, plus Sinkhorn's marginal tolerance.
    n = 7
    x = points(0, n, 2)
    cx = coupling_ref.normalised(coupling_ref.sq_dists(x, x), np.ones(n) / n, np.ones(n) / n)
    delta = min(np.sum((cx[i] - cx[j]) ** 2) / n for i in range(n) for j in range(n) if i != j)
    eps = delta / 8.0
    bound = 1.0 - (n - 1) * np.exp(-delta / eps) - STATIC.sinkhorn_tol
    xc, mask = no_anchors(2)
    out = coupling.couple(x, x, jnp.ones(n), jnp.ones(n), xc, xc, mask, hyper(eps), coupling.CouplingStatic("gw"))
    plan = np.asarray(out.plan)
    assert bool(out.converged)
    np.testing.assert_array_equal(np.argmax(plan, axis=1), np.arange(n))
    assert np.all(np.diag(plan) >= bound), (np.diag(plan), bound)


def test_coupling__anchors_recover_a_known_permutation_that_gw_alone_leaves_to_a_mirror_symmetry():
    # x is six generic points and their mirror images (an isometry R: x -> -x of the set); y is x rotated and
    # shifted, in shuffled order. Plain GW has two optima of GW 0, the permutation and the permutation composed
    # with the mirror, and puts its mass on one of them. Two anchors (off the mirror axis) leave one: paired as
    # (x_c, move(x_c)) the permutation, paired as (x_c, move(R x_c)) the mirrored one, whichever plain GW chose.
    half = points(1, 6, 2) + 0.5
    flip = np.array([-1.0, 1.0], np.float32)
    x = np.concatenate([half, half * flip])
    n = len(x)
    angle = 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move(z):
        return (z @ rot.T + np.array([5.0, -2.0])).astype(np.float32)

    perm = np.random.default_rng(2).permutation(n)  # y_j = move(x_perm[j])
    y = move(x[perm])
    truth = np.argsort(perm)  # x_i's counterpart is y_truth[i]
    mirror = truth[(np.arange(n) + n // 2) % n]
    rows = np.arange(n)

    def plan(x_c, y_c):
        out = coupling.couple(x, y, jnp.ones(n), jnp.ones(n), x_c, y_c, jnp.ones(len(x_c)), hyper(0.005), STATIC)
        assert bool(out.converged)
        return np.asarray(out.plan)

    none = np.zeros((0, 2), np.float32)
    alone = plan(none, none)
    assert max(np.sum(alone[rows, truth]), np.sum(alone[rows, mirror])) / n > 0.99
    x_c = x[[0, 3]]
    for y_c, expected in ((move(x_c), truth), (move(x_c * flip), mirror)):
        anchored = plan(x_c, y_c)
        np.testing.assert_array_equal(np.argmax(anchored, axis=1), expected)
        assert np.sum(anchored[rows, expected]) / n > 0.99


def test_coupling__marginals_are_the_weights_and_padding_gets_no_mass():
    m_x, m_y = 9, 6
    x, y = points(3, m_x, 3), points(4, m_y, 2)
    a = jnp.asarray([1, 1, 1, 1, 1, 1, 1, 0, 0], jnp.float32)  # two padded expert samples
    b = jnp.asarray([1, 1, 1, 1, 1, 0], jnp.float32)
    x_c, y_c = np.concatenate([x[:2], x[:1]]), np.concatenate([y[:2], y[:1]])
    out = coupling.couple(x, y, a, b, x_c, y_c, jnp.asarray([1.0, 1.0, 0.0]), hyper(0.02), STATIC)
    plan = np.asarray(out.plan, np.float64)
    assert bool(out.converged) and plan.min() >= 0
    assert np.sum(plan) == pytest.approx(7.0, rel=1e-5)
    np.testing.assert_allclose(plan.sum(axis=1), np.asarray(a), atol=STATIC.sinkhorn_tol * 7)
    np.testing.assert_allclose(plan.sum(axis=0), np.asarray(b) * 7 / 5, atol=STATIC.sinkhorn_tol * 7)
    assert np.all(plan[7:] == 0) and np.all(plan[:, 5] == 0)


def test_coupling__an_empty_side_couples_nothing():
    x, y = points(5, 5, 3), points(6, 4, 2)
    out = coupling.couple(x, y, jnp.zeros(5), jnp.ones(4), x[:2], y[:2], jnp.ones(2), hyper(), STATIC)
    assert np.all(np.asarray(out.plan) == 0)


def test_coupling__fused_objective_matches_a_float64_quadruple_sum():
    # Different dimensions and sizes, two anchors: ott's reported cost and the kernel's GW term at the returned
    # (normalised) plan against the literal sums in float64.
    x, y = points(7, 5, 3), points(8, 4, 2)
    x_c, y_c = x[:2], y[:2]
    alpha = 0.7
    out = coupling.couple(x, y, jnp.ones(5), jnp.ones(4), x_c, y_c, jnp.ones(2), hyper(0.05, alpha), STATIC)
    plan = np.asarray(out.plan, np.float64) / 5.0
    cx, cy, m = coupling_ref.costs(x, y, np.ones(5), np.ones(4), x_c, y_c)
    assert float(out.cost) == pytest.approx(coupling_ref.fused_objective(cx, cy, m, plan, alpha), rel=1e-4)
    assert float(out.gw_cost) == pytest.approx(coupling_ref.fused_objective(cx, cy, m, plan, 0.0), rel=1e-4)


def test_coupling__small_epsilon_finds_the_best_of_all_permutations():
    # n = 4, noisy isometric copy, one anchor: the plan's row maxima are the permutation that a brute force over
    # all 24 finds for the fused objective, and its cost approaches that permutation's as epsilon shrinks.
    x = points(9, 4, 2)
    noise = np.random.default_rng(10).normal(0.0, 0.05, (4, 2))
    perm = np.array([2, 0, 3, 1])
    y = (x[perm][:, ::-1] + noise).astype(np.float32)
    x_c, y_c = x[:1], y[np.argsort(perm)[:1]]
    alpha = 0.5
    cx, cy, m = coupling_ref.costs(x, y, np.ones(4), np.ones(4), x_c, y_c)
    best, value = coupling_ref.best_permutation(cx, cy, m, alpha)
    out = coupling.couple(x, y, jnp.ones(4), jnp.ones(4), x_c, y_c, jnp.ones(1), hyper(1e-3, alpha), STATIC)
    assert tuple(np.argmax(np.asarray(out.plan), axis=1)) == best
    assert float(out.cost) == pytest.approx(value, abs=0.02)


def test_coupling__jitted_with_a_traced_epsilon_equals_the_eager_result():
    x, y = points(11, 6, 3), points(12, 6, 2)
    args = (x, y, jnp.ones(6), jnp.ones(6), x[:2], y[:2], jnp.ones(2))
    eager = coupling.couple(*args, hyper(0.02), STATIC)
    jitted = jax.jit(lambda h: coupling.couple(*args, h, STATIC))(hyper(0.02))
    # XLA fuses the jitted Sinkhorn iterations differently: float32 rounding (1e-5 measured on entries <= 1), a
    # tenth of the marginal tolerance both solves stop at.
    np.testing.assert_allclose(np.asarray(jitted.plan), np.asarray(eager.plan), atol=STATIC.sinkhorn_tol / 10)
    assert int(jitted.n_iters) == int(eager.n_iters)


def test_coupling__a_vmapped_sweep_of_padded_sizes_equals_each_size_alone():
    # One shape for every sweep point: 8 unpaired samples a side, of which 8 or 5 are valid, and 3 anchors, of
    # which 3 or 1 are valid; each point of the vmapped batch is the unpadded problem solved alone.
    x, y, x_c, y_c = points(13, 8, 3), points(14, 8, 2), points(15, 3, 3), points(16, 3, 2)
    sizes = [(8, 3), (5, 1)]
    w = jnp.asarray([[1.0] * n + [0.0] * (8 - n) for n, _ in sizes])
    mask = jnp.asarray([[1.0] * c + [0.0] * (3 - c) for _, c in sizes])
    h = hyper(0.02)
    batch = jax.vmap(lambda wi, mi: coupling.couple(x, y, wi, wi, x_c, y_c, mi, h, STATIC))(w, mask)
    for i, (n, c) in enumerate(sizes):
        alone = coupling.couple(x[:n], y[:n], jnp.ones(n), jnp.ones(n), x_c[:c], y_c[:c], jnp.ones(c), h, STATIC)
        np.testing.assert_allclose(np.asarray(batch.plan[i])[:n, :n], np.asarray(alone.plan),
                                   atol=STATIC.sinkhorn_tol / 10)
        assert np.all(np.asarray(batch.plan[i])[n:] == 0) and bool(batch.converged[i])
        assert float(batch.cost[i]) == pytest.approx(float(alone.cost), rel=1e-3)


def test_coupling__pairs_read_off_a_plan():
    x_u = np.arange(6, dtype=np.float32).reshape(3, 2)
    y_u = np.asarray([[0.0], [10.0], [20.0]], np.float32)
    plan = jnp.asarray([[0.6, 0.3, 0.1], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # the last row is padding
    top = coupling.top_k_pairs(x_u, y_u, plan, 2)
    np.testing.assert_array_equal(np.asarray(top.row), [0, 0, 1, 1, 2, 2])
    np.testing.assert_allclose(np.asarray(top.y)[:2, 0], [0.0, 10.0])
    np.testing.assert_allclose(np.asarray(top.weight), [0.6 / 0.9, 0.3 / 0.9, 1.0, 0.0, 0.0, 0.0], rtol=1e-6)
    bar = coupling.barycentric_pairs(x_u, y_u, plan)
    np.testing.assert_allclose(np.asarray(bar.y)[:, 0], [0.3 * 10 + 0.1 * 20, 20.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(bar.weight), [1.0, 1.0, 0.0])


def test_coupling__lscde_data_groups_each_expert_samples_pairs_in_one_fold():
    x_c, y_c = points(0, 4, 3), points(1, 4, 2)
    pair_w = jnp.asarray([1.0, 1.0, 1.0, 0.0])  # one padded real pair
    plan = jnp.asarray(np.random.default_rng(2).uniform(size=(7, 5)), jnp.float32).at[6].set(0.0)
    pairs = coupling.top_k_pairs(points(3, 7, 3), points(4, 5, 2), plan, 2)
    data = coupling.lscde_data(jax.random.key(0), x_c, y_c, pair_w, pairs, n_folds=3, n_kernels=10)
    folds, w = np.asarray(data.fold_ids), np.asarray(data.sample_weight)
    np.testing.assert_array_equal(folds[:4], [0, 1, 2, 0])  # the real pairs' folds by index, as Table III's
    np.testing.assert_array_equal(folds[4:], np.repeat(np.arange(7) % 3, 2))
    np.testing.assert_allclose(w, np.concatenate([pair_w, np.asarray(pairs.weight)]))
    centres, mask = np.asarray(data.centre_idx), np.asarray(data.kernel_mask)
    assert np.all(w[centres[mask > 0]] > 0) and mask.sum() == 10  # 15 valid pairs, 10 centres among them


@pytest.mark.parametrize("change, key", [
    (dict(epsilon=0.0), "alignment.epsilon"),
    (dict(epsilon=-0.1), "alignment.epsilon"),
    (dict(alpha=-1.0), "alignment.fused_penalty"),
    (dict(kind="ot"), "alignment.kind"),
    (dict(x_u=points(0, 5, 2)), "unpaired.x"),
    (dict(y_u=points(0, 5, 3)), "unpaired.y"),
    (dict(x_u=points(0, 2, 3), y_u=points(0, 2, 2)), "alignment.n_unpaired"),
])
def test_coupling__bad_input_is_one_line_naming_the_key(change, key):
    x_u, y_u = change.get("x_u", points(0, 5, 3)), change.get("y_u", points(1, 5, 2))
    x_c, y_c = points(2, 3, 3), points(3, 3, 2)
    h = hyper(change.get("epsilon", 0.01), change.get("alpha", 1.0))
    st = coupling.CouplingStatic(kind=change.get("kind", "fgw"))
    with pytest.raises(ConfigError) as err:
        coupling.couple(x_u, y_u, jnp.ones(len(x_u)), jnp.ones(len(y_u)), x_c, y_c, jnp.ones(3), h, st)
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"invalid config: {key}=")


def test_coupling__importing_jaxal_does_not_load_ott():
    import subprocess
    import sys

    code = "import sys, jaxal, jaxal.api, jaxal.core.coupling; print(any(m.startswith('ott') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
