"""The bench's figure: scaling.png, the grid experiment's run time against its repetitions and its grid size."""

from __future__ import annotations

import numpy as np

from jaxal import report


def plot_scaling(data: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    if data["reps"]:
        n, sec = zip(*data["reps"], strict=True)
        ax = axes[0]
        ax.plot(n, sec, marker="o", label="run [s]")
        ax.plot(n, np.asarray(sec) / np.asarray(n), marker="s", label="per repetition [s]")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(n, [str(v) for v in n])
        ax.minorticks_off()
        ax.set_xlabel("repetitions in the batch")
        ax.set_ylabel("seconds")
        ax.set_title("grid experiment (15x15 agent), 3 conditions x 5 methods")
        ax.legend(fontsize=8)
    if data["grids"]:
        side, per = zip(*data["grids"], strict=True)
        ax = axes[1]
        states = np.asarray(side) ** 2
        ax.plot(states, per, marker="o")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(states, [f"{v}x{v}" for v in side])
        ax.minorticks_off()
        ax.set_xlabel("agent grid")
        ax.set_ylabel("seconds per repetition")
        ax.set_title("grid size")
    fig.tight_layout()
    report.save_figure(fig, path)
    plt.close(fig)
