"""The batch's progress per chunk: the same chunks and numbers as ``jax.lax.map``, and a line at each tenth."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import progress


def _one(key):
    x = jax.random.normal(key, (5, 3))
    return {"mean": jnp.mean(x @ x.T), "row": x[0]}


@pytest.mark.parametrize("n, size", [(10, 3), (8, 4), (2, 5)])
def test_progress__chunked_map_equals_lax_map(n, size):
    keys = jax.random.split(jax.random.key(0), n)
    want = jax.jit(lambda k: jax.lax.map(_one, k, batch_size=size))(keys)
    got = jax.jit(lambda k: progress.chunked_map(_one, k, size))(keys)
    for name in want:
        np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(want[name]), err_msg=name)


def test_progress__one_line_per_tenth_with_the_time_left(caplog):
    keys = jax.random.split(jax.random.key(1), 10)
    fn = jax.jit(lambda k: progress.chunked_map(_one, k, 3))  # chunks of 3, 3, 3, then the remainder 1
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        progress.PROGRESS.start(10)
        jax.block_until_ready(fn(keys))
        jax.effects_barrier()
    lines = [r.getMessage() for r in caplog.records if r.name == "jaxal.progress"]
    assert [ln.split(" done")[0] for ln in lines] == [f"repetitions {d}/10" for d in (3, 6, 9, 10)], lines
    assert all("s left" in ln for ln in lines) and lines[-1].endswith("about 0 s left")


def test_progress__many_chunks_at_most_ten_lines(caplog):
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        progress.PROGRESS.start(100)
        for _ in range(100):
            progress.PROGRESS.add(1)
    assert len([r for r in caplog.records if r.name == "jaxal.progress"]) == progress.STEPS


@pytest.mark.parametrize("n, want", [(1, 1), (2, 2), (3, 3), (7, 7), (20, 2), (23, 3), (25, 3), (30, 3),
                                     (320, 32)])
def test_progress__chunk_size_by_default(n, want):
    """About a tenth of the repetitions a chunk, at least 2 (a batch of one rounds differently), and at most a
    tenth of n wasted on padding; one chunk where no split qualifies."""
    size = progress.chunk_size(n)
    assert size == want
    n_chunks = -(-n // size)
    assert n_chunks <= progress.STEPS and n_chunks * size - n <= progress.MAX_PADDING * n
    assert size >= min(n, progress.MIN_CHUNK)


@pytest.mark.parametrize("n, max_batch, want", [(20, 1, 1), (20, 8, 8), (5, 8, 5)])
def test_progress__max_batch_caps_the_chunk(n, max_batch, want):
    assert progress.chunk_size(n, max_batch) == want


def test_progress__padded_chunks_report_only_real_repetitions(caplog):
    keys = jax.random.split(jax.random.key(2), 7)
    fn = jax.jit(lambda k: progress.chunked_map(_one, k, 3))  # 3 + 3 + 1 real (2 padded copies)
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        progress.PROGRESS.start(7)
        out = jax.block_until_ready(fn(keys))
        jax.effects_barrier()
    assert out["row"].shape == (7, 3)
    np.testing.assert_array_equal(np.asarray(out["row"]), np.asarray(jax.vmap(_one)(keys)["row"]))
    lines = [r.getMessage() for r in caplog.records if r.name == "jaxal.progress"]
    assert [ln.split(" done")[0] for ln in lines] == [f"repetitions {d}/7" for d in (3, 6, 7)], lines
