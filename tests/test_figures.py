"""Every figure of every domain, rendered from a real run at tiny sizes: no two pieces of text overlap (boxes from
the renderer, ``jaxal.figures.overlapping_texts``), colour bars are labelled and shared where panels are compared,
grids have integer ticks, every axis is labelled, Fig. 3 has a legend, and FrozenLake writes its lake figure."""

from __future__ import annotations

import os

import numpy as np
import pytest

from jaxal import figures as jfig
from jaxal import io
from jaxal.io import new_figure
from jaxal.io import save_figure as SAVE_FIGURE  # before any patch
from tests.conftest import TINY_GRID

QUICK_GRID = [a for a in TINY_GRID if not a.startswith("experiment.figures")]
RUNS = {
    "grid3d2d": QUICK_GRID,
    "table3": [*[a for a in QUICK_GRID if not a.startswith("domain.goals")], "experiment=table3",
               "domain.goals=[[4,4,4]]", "experiment.sweep.n_paired=[6,10,20]"],
    "linkarms": ["domain=linkarms", "experiment.n_reps=2", "reirl.n_iters=30", "reirl.n_samples=64",
                 "vi.n_sweeps=200"],
    "mc2pendulum": ["domain=mc2pendulum", "domain.n_demos=3", "domain.n_paired=30", "domain.explore_candidates=32",
                    "domain.dpg.n_episodes=12", "domain.dpg.chunk=6", "domain.dpg.max_steps=60",
                    "domain.dpg.window=4", "lscde.n_kernels=30", "lscde.sigma_grid=[0.3,1.0]",
                    "lscde.lambda_grid=[0.1,1.0]", "reirl.n_samples=40", "reirl.n_iters=10", "experiment.n_reps=2"],
    "frozenlake": ["domain=frozenlake", "domain.map_name=4x4", "domain.goals=[[0,3],[3,3]]", "domain.n_paired=20",
                   "domain.n_demos=5", "domain.horizon=10", "reirl.n_samples=50", "reirl.n_iters=30",
                   "vi.n_sweeps=100", "experiment.n_reps=2"],
}
EXPECTED = {
    "grid3d2d": {"fig2_reward.png"},
    "table3": {"fig_table3.png"},
    "linkarms": {"fig3_pairs.png", "fig4_posture.png"},
    "mc2pendulum": {"fig5_learning.png", "fig5_pairs.png", "fig5_reward.png"},
    "frozenlake": {"fig_lake.png"},
}
# Figures whose panels are images on one colour scale (each must have one shared, labelled colour bar).
SHARED_SCALE = {"fig2_reward.png", "fig5_reward.png", "fig_lake.png"}
GRIDS = {"fig2_reward.png", "fig_lake.png"}


def _run(name: str, out_dir: str, monkeypatch) -> dict:
    """Run the domain in this process with Hydra's composition (as the CLI does); the figures it saves, by file."""
    from hydra import compose, initialize_config_dir

    from jaxal import cli
    from jaxal.domains import grid3d2d
    from jaxal.domains.linkarms import plots as arms_plots
    from jaxal.domains.mc2pendulum import plots
    from jaxal.paths import CONFIG_DIR

    saved = {}

    def capture(fig, path, tight=True):
        saved[os.path.basename(path)] = fig
        SAVE_FIGURE(fig, path, tight)

    for module in (io, grid3d2d, arms_plots, plots):
        monkeypatch.setattr(module, "save_figure", capture)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3", job_name="jaxal"):
        cfg = compose(config_name="config", overrides=RUNS[name])
    cli.run(cfg, out_dir)
    return saved


class Rendered(dict):
    """name -> (folder, saved figures), each run once, when first asked for (``-k`` selects fewer runs)."""

    def __init__(self, factory):
        super().__init__()
        self.factory = factory

    def __missing__(self, name):
        with pytest.MonkeyPatch.context() as monkeypatch:
            folder = str(self.factory.mktemp(name))
            self[name] = (folder, _run(name, folder, monkeypatch))
        return self[name]

    def figure(self, file: str):
        (name,) = [n for n, files in EXPECTED.items() if file in files]
        return self[name][1][file]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return Rendered(tmp_path_factory)


@pytest.mark.parametrize("name", list(RUNS))
def test_figures__every_figure_is_written_and_no_text_overlaps(rendered, name):
    folder, saved = rendered[name]
    assert set(saved) == EXPECTED[name]
    for file, fig in saved.items():
        assert os.path.getsize(os.path.join(folder, file)) > 1000, file
        assert fig.get_layout_engine() is not None, f"{file}: no layout engine"
        assert jfig.overlapping_texts(fig) == [], file
        for ax in fig.axes:
            if ax.get_label() == "<colorbar>":
                assert ax.get_ylabel() or ax.get_xlabel(), f"{file}: a colour bar without a label"
                continue
            assert ax.get_xlabel() and (ax.get_ylabel() or ax.get_shared_y_axes().get_siblings(ax) != [ax]), \
                f"{file}: an axis without a label"


@pytest.mark.parametrize("file", sorted(SHARED_SCALE))
def test_shared_scale__compared_panels_share_one_labelled_colour_bar(rendered, file):
    fig = rendered.figure(file)
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 1 and bars[0].get_ylabel() == "mean normalised reward"
    images = [im for ax in fig.axes for im in ax.get_images()]
    assert len({im.get_clim() for im in images}) == 1  # one colour scale


@pytest.mark.parametrize("file", sorted(GRIDS))
def test_grid_ticks__are_whole_numbers(rendered, file):
    fig = rendered.figure(file)
    fig.canvas.draw()
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            continue
        for ticks in (ax.get_xticks(), ax.get_yticks()):
            assert np.all(ticks == np.round(ticks)), (file, ticks)


def test_fig3__has_a_legend_for_its_colours(rendered):
    fig = rendered["linkarms"][1]["fig3_pairs.png"]
    texts = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert texts == ["straight (bend 0)", "bent +90 deg", "bent -90 deg"]


def test_fig_lake__arrows_on_every_cell_but_holes_and_goal(rendered):
    from matplotlib.quiver import Quiver

    fig = rendered["frozenlake"][1]["fig_lake.png"]
    arrows = [c for ax in fig.axes for c in ax.collections if isinstance(c, Quiver)]
    assert len(arrows) == 2 and all(a.N == 16 - 5 for a in arrows)  # the 4x4 map: 4 holes and G


def test_overlapping_texts__finds_a_colour_bar_over_the_next_panel():
    """The check itself: the old Fig. 2 layout (a colour bar per panel, no layout engine) overlaps."""
    def draw(layout):
        fig = new_figure(figsize=(9, 3), layout=layout)
        for ax in fig.subplots(1, 3):
            fig.colorbar(ax.imshow(np.arange(225.0).reshape(15, 15) * 100), ax=ax, fraction=0.046)
            ax.set_ylabel("y")
        return fig

    assert jfig.overlapping_texts(draw(None))
    assert jfig.overlapping_texts(draw("constrained")) == []


@pytest.mark.parametrize("paper_grid", [True, False])
def test_sweep_figure__shows_the_papers_table_iii_only_on_its_task(tmp_path, monkeypatch, paper_grid):
    """The Table III figure carries the paper's six points (mean, sd bars) on the paper's grid and goal only."""
    import types

    from jaxal import config
    from jaxal.domains import grid3d2d

    cfg = {"domain": {"name": "grid3d2d", "goals": [[12, 12, 12]]},
           "experiment": {"name": "table3", "methods": ["Proposed"],
                          "sweep": {"n_paired": [10, 25, 50, 100, 150, 200]}}}
    if not paper_grid:
        cfg["domain"].update(expert_shape=[13, 13, 13], agent_shape=[13, 13])
    s = config.load(cfg)
    saved = {}
    monkeypatch.setattr(grid3d2d, "save_figure", lambda fig, path, tight=True: saved.setdefault("fig", fig))
    res = types.SimpleNamespace(metrics={"policy_loss_1e-2": np.linspace(1, 2, 6 * 3).reshape(1, 1, 6, 3)})
    grid3d2d._sweep_figure(res, s, str(tmp_path))
    (ax,) = saved["fig"].axes
    labels = ax.get_legend_handles_labels()[1]
    assert ("paper, Table III (12,12,12) (mean, sd)" in labels) is paper_grid
    if paper_grid:
        (points,) = [ln for ln in ax.get_lines() if ln.get_marker() == "s"]
        np.testing.assert_array_equal(points.get_ydata(), [4.49, 2.84, 1.35, 1.59, 1.54, 1.31])
    assert jfig.overlapping_texts(saved["fig"]) == []
