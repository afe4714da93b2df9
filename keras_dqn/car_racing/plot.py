"""Report 003's `plot`: its training figure (scores faded, the 100-episode average bold) from a
run's log.csv, several runs' averages on one figure (its figure 31), and the test figures
(figures 32-33: test scores with their running mean, and their histogram)."""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from keras_dqn.plotting import read_log, running_average  # noqa: E402

AVERAGE_WINDOW = 100
SOLVED = 900  # CarRacing's threshold: a 100-episode average of 900


def _scores(run_dir):
    rows = read_log(Path(run_dir) / "log.csv")
    return np.array([float(r["score"]) for r in rows])


def training_figure(run_dir, filename=None):
    """Scores per episode (faded) and their running average over 100 episodes (bold)."""
    scores = _scores(run_dir)
    filename = Path(filename or Path(run_dir) / "car_training.png")
    fig, ax = plt.subplots(figsize=(8, 4.5))
    episodes = np.arange(1, len(scores) + 1)
    ax.plot(episodes, scores, color="C0", alpha=0.3, linewidth=0.8, label="score")
    ax.plot(episodes, running_average(scores, AVERAGE_WINDOW), color="C0", linewidth=2,
            label=f"average of the last {AVERAGE_WINDOW}")
    ax.axhline(SOLVED, color="grey", linestyle="--", linewidth=0.8, label=f"solved ({SOLVED})")
    ax.set_xlabel("episode")
    ax.set_ylabel("score")
    ax.set_title(Path(run_dir).name)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(filename, dpi=100)
    plt.close(fig)
    return [filename]


def average_curve(run_dir, by="episode"):
    """(x, 100-episode running average of the scores): x the episode, or the agent steps done
    when each episode ended (`by="steps"`)."""
    if by not in ("episode", "steps"):
        raise ValueError(f"by={by!r}: episode or steps")
    rows = read_log(Path(run_dir) / "log.csv")
    scores = np.array([float(r["score"]) for r in rows])
    x = (np.array([int(r["steps"]) for r in rows]) if by == "steps"
         else np.arange(1, len(scores) + 1))
    return x, running_average(scores, AVERAGE_WINDOW)


def compare_figure(run_dirs, filename, by="episode"):
    """The 100-episode averages of several runs on one figure, labelled by folder name, against
    the episode (the report's figure 31) or the agent steps at each episode's end (`by="steps"`:
    runs whose episodes differ in length compared at the same budget)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for run_dir in run_dirs:
        ax.plot(*average_curve(run_dir, by), linewidth=1.5, label=Path(run_dir).name)
    ax.axhline(SOLVED, color="grey", linestyle="--", linewidth=0.8)
    ax.set_xlabel("agent steps" if by == "steps" else "episode")
    ax.set_ylabel(f"average score (last {AVERAGE_WINDOW})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(filename, dpi=100)
    plt.close(fig)
    return Path(filename)


def test_figures(scores, folder, name="test"):
    """The test's scores with their running mean (figure 32) and their histogram (figure 33)."""
    folder = Path(folder)
    scores = np.asarray(scores, dtype=float)
    episodes = np.arange(1, len(scores) + 1)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(episodes, scores, color="C0", alpha=0.3, label="score")
    ax.plot(episodes, running_average(scores, AVERAGE_WINDOW), color="C0", linewidth=2,
            label=f"average of the last {AVERAGE_WINDOW}")
    ax.set_xlabel("test episode")
    ax.set_ylabel("score")
    ax.set_title(f"{name}: {scores.mean():.1f} ± {scores.std():.1f} over {len(scores)} episodes")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    curve = folder / f"{name}_scores.png"
    fig.savefig(curve, dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(scores, bins=20, color="C0")
    ax.set_xlabel("score")
    ax.set_ylabel("episodes")
    ax.set_title("histogram of the test scores")
    fig.tight_layout()
    histogram = folder / f"{name}_histogram.png"
    fig.savefig(histogram, dpi=100)
    plt.close(fig)
    return [curve, histogram]
