"""The thesis's training figure (figures 5.23-5.32): epsilon as a line on the left axis, the
scores (mode 0) or their running average over the last 21 episodes (mode 1) as a scatter on the
right axis. Written to PNG with the Agg backend; never shown."""
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from keras_dqn.errors import UserError  # noqa: E402

RUNNING_WINDOW = 21  # the thesis's y[max(0, t - 20):(t + 1)]


def running_average(y, window=RUNNING_WINDOW):
    y = np.asarray(y, dtype=float)
    sums = np.cumsum(np.insert(y, 0, 0.0))
    starts = np.maximum(np.arange(1, len(y) + 1) - window, 0)
    return (sums[1:] - sums[starts]) / (np.arange(1, len(y) + 1) - starts)


def plot(x, y, z=None, mode=0, filename=None):
    """x episodes, y scores, z epsilons; mode 0 scores, mode 1 running average."""
    fig = plt.figure()
    ax = fig.add_subplot(111, label="1")
    ax2 = fig.add_subplot(111, label="2", frame_on=False)
    if z is not None:
        ax.plot(x, z, color="C0")
    ax.set_xlabel("Game", color="C0")
    ax.set_ylabel("Epsilon", color="C0")
    ax.tick_params(axis="x", colors="C0")
    ax.tick_params(axis="y", colors="C0")
    values = np.asarray(y, dtype=float) if mode == 0 else running_average(y)
    label = "Score" if mode == 0 else f"Average score (last {RUNNING_WINDOW})"
    if len(values):
        ax2.text(0.01, 0.97, f"Max Score={values.max():g}\nMin Score={values.min():g}",
                 transform=ax2.transAxes, va="top", fontsize=8)
    ax2.scatter(x, values, color="C1", s=6)
    ax2.axes.get_xaxis().set_visible(False)
    ax2.yaxis.tick_right()
    ax2.set_ylabel(label, color="C1")
    ax2.yaxis.set_label_position("right")
    ax2.tick_params(axis="y", colors="C1")
    ax.set_title(Path(filename).stem if filename else label)
    if filename is not None:
        fig.savefig(filename, dpi=100)
    plt.close(fig)


def read_log(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def log_rows(path, then="give a run folder made by training"):
    """`read_log`, or a UserError naming the file where it cannot be read as a CSV."""
    try:
        return read_log(path)
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        why = getattr(error, "strerror", None) or error
        raise UserError(f"{path}: not readable as a log.csv ({why}); {then}") from None


def log_columns(path, **kinds):
    """The named columns of a log.csv, each parsed by its kind (`steps=int`): a UserError that
    names the file and the row where it is not a log this tool wrote, never a traceback."""
    rows = log_rows(path)
    columns = {name: [] for name in kinds}
    for number, row in enumerate(rows, start=2):  # the header is line 1
        try:
            for name, kind in kinds.items():
                columns[name].append(kind(row[name]))
        except (KeyError, TypeError, ValueError):
            raise UserError(f"{path}, line {number}: not a row of this tool's log.csv (it needs "
                            f"{', '.join(kinds)}); give a run folder made by training") from None
    return columns


def plot_run(run_dir):
    """Redraw train_plot.png and average_plot.png from the run's log.csv; returns their paths."""
    run_dir = Path(run_dir)
    log = log_columns(run_dir / "log.csv", episode=int, score=float, epsilon=float)
    x, y, z = log["episode"], log["score"], log["epsilon"]
    paths = [run_dir / "train_plot.png", run_dir / "average_plot.png"]
    for mode, path in enumerate(paths):
        plot(x, y, z, mode, path)
    return paths


def _seeds_curve(run_dirs, window):
    """(env-step grid, each run's last-`window` episode average on it): runs of one setting."""
    curves = []
    for run_dir in run_dirs:
        log = log_columns(Path(run_dir) / "log.csv", steps=int, score=float)
        if not log["steps"]:
            raise UserError(f"{run_dir}/log.csv holds no episode yet: nothing to draw")
        steps = np.array(log["steps"])
        curves.append((steps, running_average(log["score"], window)))
    end = min(steps[-1] for steps, _ in curves)
    grid = np.linspace(0, end, 200)
    return grid, np.array([np.interp(grid, steps, average) for steps, average in curves])


def seeds_figure(run_dirs, filename, window=20):
    """Several runs of one preset (seeds): the mean over runs of each run's last-`window`
    episode average, on a common env-step grid, with the min-max band; returns the path."""
    return sweep_figure({f"mean of {len(run_dirs)} runs": run_dirs}, filename, window)


def sweep_figure(groups, filename, window=20):
    """`seeds_figure` for several settings on one axis (the car-racing report's figure 31 with
    a band): {label: run folders} -> each label's mean curve and min-max band over its runs."""
    fig, ax = plt.subplots()
    for index, (name, run_dirs) in enumerate(groups.items()):
        grid, values = _seeds_curve(run_dirs, window)
        color = f"C{index % 10}"
        ax.fill_between(grid, values.min(axis=0), values.max(axis=0), alpha=0.25, color=color,
                        label="min-max" if len(groups) == 1 else None)
        ax.plot(grid, values.mean(axis=0), color=color,
                label=name if len(groups) == 1 else
                f"{name} ({len(run_dirs)} run{'s' if len(run_dirs) > 1 else ''})")
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"training score (average of the last {window} episodes)")
    ax.set_title(Path(filename).stem)
    ax.legend(fontsize=8)
    fig.savefig(filename, dpi=100)
    plt.close(fig)
    return Path(filename)
