"""The batch's progress per chunk: the numbers of one vmap, a line at each tenth, and a cacheable program."""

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
def test_progress__chunks_give_the_outputs_of_one_vmap(n, size):
    keys = jax.random.split(jax.random.key(0), n)
    want = jax.jit(jax.vmap(_one))(keys)
    fn = jax.jit(jax.vmap(_one))
    got = progress.run_in_chunks(fn, keys, size)
    for name in want:
        assert got[name].shape == want[name].shape
        np.testing.assert_array_equal(got[name], np.asarray(want[name]), err_msg=name)


def test_progress__pad_keys_repeats_the_last_key():
    keys = jnp.arange(7)
    chunks = progress.pad_keys(keys, 3)
    assert [c.tolist() for c in chunks] == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]


def test_progress__one_line_per_tenth_with_the_time_left(caplog):
    keys = jax.random.split(jax.random.key(1), 10)
    fn = jax.jit(jax.vmap(_one))  # chunks of 3, 3, 3, then 1 real key and 2 padded copies
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        progress.PROGRESS.start(10)
        progress.run_in_chunks(fn, keys, 3)
    lines = [r.getMessage() for r in caplog.records if r.name == "jaxal.progress"]
    assert [ln.split(" done")[0] for ln in lines] == [f"repetitions {d}/10" for d in (3, 6, 9, 10)], lines
    assert all("s left" in ln for ln in lines) and lines[-1].endswith("about 0 s left")


def test_progress__the_compiled_batch_holds_no_host_callback():
    """JAX's persistent compilation cache skips programs with host callbacks: the batch must not hold one, or every
    run recompiles (the chunks are driven from the host instead)."""
    from jaxal import config, experiment
    from jaxal.domains import grid3d2d
    from tests.conftest import tiny_grid_dict

    s = config.load(tiny_grid_dict())
    dom = grid3d2d.build(s)
    keys = experiment.repetition_keys(0, 2)
    text = experiment.make_batch(dom, s).lower(dom.params, config.hypers(s), keys).as_text()
    assert "callback" not in text.lower()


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
    fn = jax.jit(jax.vmap(_one))  # 3 + 3 + 1 real (2 padded copies)
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        progress.PROGRESS.start(7)
        out = progress.run_in_chunks(fn, keys, 3)
    assert out["row"].shape == (7, 3)
    np.testing.assert_array_equal(out["row"], np.asarray(jax.vmap(_one)(keys)["row"]))
    lines = [r.getMessage() for r in caplog.records if r.name == "jaxal.progress"]
    assert [ln.split(" done")[0] for ln in lines] == [f"repetitions {d}/7" for d in (3, 6, 7)], lines
