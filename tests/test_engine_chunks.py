"""The engine's chunk runner: padded chunks give the outputs of one call over every key, unpadded chunks thread a
carry exactly as one scan over every step does, and each chunk shape compiles once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.engine import chunks


def _one(key):
    x = jax.random.normal(key, (5, 3))
    return {"mean": jnp.mean(x @ x.T), "row": x[0]}


@pytest.mark.parametrize("n, size", [(10, 3), (8, 4), (2, 5), (1, 1)])
def test_chunks__padded_chunks_give_the_outputs_of_one_vmap(n, size):
    keys = jax.random.split(jax.random.key(0), n)
    fn = jax.jit(jax.vmap(_one))
    want = fn(keys)
    chunking = chunks.Chunking(n, min(size, n))
    compiled = chunks.compile_chunks(lambda k: fn.lower(k), keys, chunking)
    assert list(compiled) == [chunking.size]  # every chunk one shape: one compile
    _, got = chunks.run_chunks(lambda _, k: (None, compiled[chunking.size](k)), keys, chunking)
    for name in want:
        assert got[name].shape == want[name].shape
        np.testing.assert_array_equal(got[name], np.asarray(want[name]), err_msg=name)


def test_chunks__a_padded_chunk_repeats_the_last_key_and_a_short_one_stops():
    keys = jnp.arange(7)
    assert [c.tolist() for c in chunks.Chunking(7, 3).pieces(keys)] == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]
    assert [c.tolist() for c in chunks.Chunking(7, 3, pad=False).pieces(keys)] == [[0, 1, 2], [3, 4, 5], [6]]
    grid = jnp.arange(14).reshape(2, 7)
    last = chunks.Chunking(7, 3, axis=1, pad=False).pieces(grid)[-1]
    assert last.tolist() == [[6], [13]]


def _scan(carry, xs):
    """A learning loop in miniature: the carry accumulates, each step emits what it saw (int32, like DPG's steps)."""

    def step(c, x):
        c = c * 0.5 + x.astype(c.dtype)
        return c, (c * 10).astype(jnp.int32)

    return jax.lax.scan(step, carry, xs)


@pytest.mark.parametrize("n, size", [(12, 5), (12, 4), (12, 12), (3, 5)])
def test_chunks__a_carry_through_short_chunks_is_one_scan_over_every_step(n, size):
    """The forward-RL way: steps along axis 1 of [B, n], the carry threaded, the last chunk shorter (never padded:
    padded steps would move the carry)."""
    fn = jax.jit(jax.vmap(_scan))
    xs = jnp.arange(2 * n).reshape(2, n) % 7
    carry0 = jnp.zeros(2, jnp.float32)
    want_carry, want = fn(carry0, xs)
    chunking = chunks.Chunking(n, size, axis=1, pad=False)
    compiled = chunks.compile_chunks(lambda k: fn.lower(carry0, k), xs, chunking)
    lengths = sorted({stop - start for start, stop in chunking.bounds()})
    assert sorted(compiled) == lengths and len(lengths) <= 2
    seen = []
    carry, got = chunks.run_chunks(lambda c, k: compiled[k.shape[1]](c, k), xs, chunking, carry0,
                                   after=lambda start, stop, c, out: seen.append((start, stop, out.shape)))
    np.testing.assert_array_equal(np.asarray(carry), np.asarray(want_carry))
    np.testing.assert_array_equal(got, np.asarray(want))
    assert seen == [(a, b, (2, b - a)) for a, b in chunking.bounds()] and seen[-1][1] == n


@pytest.mark.parametrize("n, want", [(1, 1), (2, 2), (3, 3), (7, 7), (20, 2), (23, 3), (25, 3), (30, 3),
                                     (320, 32)])
def test_chunks__chunk_size_by_default(n, want):
    """About a tenth of the repetitions a chunk, at least 2 (a batch of one rounds differently), and at most a
    tenth of n wasted on padding; one chunk where no split qualifies."""
    size = chunks.chunk_size(n)
    assert size == want
    n_chunks = -(-n // size)
    assert n_chunks <= chunks.STEPS and n_chunks * size - n <= chunks.MAX_PADDING * n
    assert size >= min(n, chunks.MIN_CHUNK)


@pytest.mark.parametrize("n, max_batch, want", [(20, 1, 1), (20, 8, 8), (5, 8, 5)])
def test_chunks__max_batch_caps_the_chunk(n, max_batch, want):
    assert chunks.chunk_size(n, max_batch) == want
