"""The batch's progress log: a line at each tenth of the repetitions with the time left, only real repetitions
counted, and a batch program that holds no host callback (so the compilation cache keeps it)."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import progress
from jaxal.engine import chunks


def _one(key):
    x = jax.random.normal(key, (5, 3))
    return {"mean": jnp.mean(x @ x.T), "row": x[0]}


def _logged_run(keys, size: int):
    """The batch's way of running chunks: each finished chunk's real repetitions counted in a ``Progress``."""
    fn = jax.jit(jax.vmap(_one))
    log = progress.Progress(keys.shape[0])
    _, out = chunks.run_chunks(lambda _, k: (None, fn(k)), keys, chunks.Chunking(keys.shape[0], size),
                               after=lambda start, stop, _c, _o: log.add(stop - start))
    return out


def _lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "jaxal.progress"]


def test_progress__one_line_per_tenth_with_the_time_left(caplog):
    keys = jax.random.split(jax.random.key(1), 10)  # chunks of 3, 3, 3, then 1 real key and 2 padded copies
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        _logged_run(keys, 3)
    lines = _lines(caplog)
    assert [ln.split(" done")[0] for ln in lines] == [f"repetitions {d}/10" for d in (3, 6, 9, 10)], lines
    assert all("s left" in ln for ln in lines) and lines[-1].endswith("about 0 s left")


def test_progress__padded_chunks_report_only_real_repetitions(caplog):
    keys = jax.random.split(jax.random.key(2), 7)  # 3 + 3 + 1 real (2 padded copies)
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        out = _logged_run(keys, 3)
    assert out["row"].shape == (7, 3)
    np.testing.assert_array_equal(out["row"], np.asarray(jax.vmap(_one)(keys)["row"]))
    assert [ln.split(" done")[0] for ln in _lines(caplog)] == [f"repetitions {d}/7" for d in (3, 6, 7)]


def test_progress__many_chunks_at_most_ten_lines(caplog):
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        log = progress.Progress(100)
        for _ in range(100):
            log.add(1)
    assert len(_lines(caplog)) == progress.STEPS


def test_progress__each_batch_has_its_own_log(caplog):
    """Two logs do not share counts (no process-wide progress): each reports its own batch's tenths."""
    with caplog.at_level(logging.INFO, logger="jaxal.progress"):
        a, b = progress.Progress(4), progress.Progress(2)
        a.add(2)
        b.add(2)
    assert _lines(caplog)[0].startswith("repetitions 2/4") and _lines(caplog)[1].startswith("repetitions 2/2")


def test_progress__the_compiled_batch_holds_no_host_callback():
    """JAX's persistent compilation cache skips programs with host callbacks: the batch must not hold one, or every
    run recompiles (the chunks are driven from the host instead)."""
    from jaxal import config
    from jaxal.core.keys import repetition_keys
    from jaxal.domains import grid3d2d
    from jaxal.engine.batch import make_batch
    from tests.conftest import tiny_grid_dict

    s = config.load(tiny_grid_dict())
    dom = grid3d2d.build(s)
    keys = repetition_keys(0, 2)
    text = make_batch(dom, s).lower(dom.params, config.hypers(s), keys).as_text()
    assert "callback" not in text.lower()
