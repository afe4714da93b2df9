"""A preset's result over seeds, reported as Agarwal et al. (2021) ask: each seed's final test,
the mean, the median and the interquartile mean with a 95 % bootstrap interval, and a figure of
the seeds' distribution.

    python main.py --config mountain_car --seed S --run-dir R --json > sS.json   # for each seed
    python bench/seeds_summary.py s*.json --threshold -110 --out seeds.png

Each file is a run's `--json` output; its last line holds `final_eval` (the preset's own test).
"""
import argparse
import json
from pathlib import Path

import numpy as np


def read_test(path):
    """(the run's complete final test, None) from its --json output, or (None, why not)."""
    try:
        lines = Path(path).read_text().strip().splitlines()
        summary = json.loads(lines[-1]) if lines else {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        return None, (f"not a run's --json output ({error}); give the files `main.py ... "
                      f"--json > FILE` wrote")
    test = summary.get("final_eval") if isinstance(summary, dict) else None
    if not test or not test.get("complete"):
        return None, "no complete final test in its last line (a stopped run is not a result)"
    return test, None


def final_test(path):
    """The run's final test from its --json output, or exit with one line saying why not."""
    test, why = read_test(path)
    if test is None:
        raise SystemExit(f"{path}: {why}")
    return test


def iqm(values):
    """The mean of the middle half (the interquartile mean), as rliable computes it."""
    ordered = np.sort(values)
    cut = int(np.floor(len(ordered) * 0.25))
    return ordered[cut:len(ordered) - cut].mean()


def bootstrap(values, statistic, draws=10_000, seed=0):
    rng = np.random.default_rng(seed)
    stats = [statistic(rng.choice(values, len(values))) for _ in range(draws)]
    return np.percentile(stats, [2.5, 97.5])


def figure(names, means, stds, threshold, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.2))
    order = np.argsort(means)
    ax.errorbar(np.arange(len(means)), means[order], yerr=stds[order], fmt="o", capsize=3)
    ax.set_xticks(np.arange(len(means)), [names[i] for i in order])
    if threshold is not None:
        ax.axhline(threshold, color="C3", linestyle="--", label=f"solved ({threshold:g})")
        ax.legend(loc="lower right")
    ax.set_xlabel("seed (sorted by its test mean)")
    ax.set_ylabel("final test: mean ± std")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+")
    parser.add_argument("--threshold", type=float, help="the env's solved score")
    parser.add_argument("--out", help="the figure of the seeds' distribution")
    args = parser.parse_args()
    tests = [final_test(path) for path in args.files]
    names = [Path(path).stem for path in args.files]
    means = np.array([test["mean"] for test in tests])
    stds = np.array([test["std"] for test in tests])
    for name, test in zip(names, tests):
        solved = "" if args.threshold is None else (
            "  solved" if test["mean"] >= args.threshold else "  not solved")
        print(f"{name}: {test['mean']:.1f} ± {test['std']:.1f} over {test['episodes']} "
              f"episodes{solved}")
    low, high = bootstrap(means, iqm)
    print(f"{len(means)} seeds: mean {means.mean():.1f}, median {np.median(means):.1f}, "
          f"IQM {iqm(means):.1f} (95 % bootstrap {low:.1f} to {high:.1f})")
    if args.threshold is not None:
        print(f"solved on {(means >= args.threshold).sum()} of {len(means)} seeds")
    if args.out:
        print(figure(names, means, stds, args.threshold, args.out))


if __name__ == "__main__":
    main()
