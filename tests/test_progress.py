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
