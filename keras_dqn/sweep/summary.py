"""A sweep's summary: one row per configuration (printed, and SWEEP/summary.csv) and the
comparison figure (SWEEP/comparison.png), from the finished trials' result.json and log.csv."""
import csv
import json
import math
from pathlib import Path

import numpy as np

from keras_dqn.sweep.trial import OUTPUT, RESULT

COLUMNS = ("configuration", "seeds", "final test", "best evaluation", "steps",
           "wall time per trial")


def finished(sweep_dir, trial):
    return (Path(sweep_dir) / trial["name"] / RESULT).exists()


def result_of(sweep_dir, name):
    return json.loads((Path(sweep_dir) / name / RESULT).read_text())


def describe_trial(sweep_dir, name, why=None):
    """The line printed when a trial ends."""
    if not (Path(sweep_dir) / name / RESULT).exists():
        return f"{name}: did not finish ({why or 'stopped'}); see {Path(sweep_dir) / name / OUTPUT}"
    result = result_of(sweep_dir, name)
    final = result["summary"].get("final_eval")
    test = f"final test {final['mean']:.1f} ± {final['std']:.1f}" if final else "no final test"
    return (f"{name}: finished ({test}, {result['summary']['steps']:,} steps, "
            f"{result['wall_seconds']:.0f} s)")


def mean_std(values):
    """Mean and population std (ddof 0) of the finite values, or (None, None)."""
    values = [v for v in values if v is not None and math.isfinite(v)]
    return (float(np.mean(values)), float(np.std(values))) if values else (None, None)


def summary_rows(sweep_dir, state):
    """One row per configuration: its seeds' final tests and best evaluations (mean ± std over
    the seeds that finished), each seed's final test, steps and wall time per trial."""
    rows = []
    for index, configuration in enumerate(state["configurations"]):
        trials = [t for t in state["trials"] if t["configuration"] == index]
        results = [result_of(sweep_dir, t["name"]) for t in trials if finished(sweep_dir, t)]
        finals = [(r["summary"].get("final_eval") or {}).get("mean") for r in results]
        final_mean, final_std = mean_std(finals)
        best_mean, best_std = mean_std([r["summary"].get("best_eval") for r in results])
        rows.append({"configuration": configuration["label"], **configuration["params"],
                     "seeds": f"{len(results)}/{len(trials)}", "final_mean": final_mean,
                     "final_std": final_std, "best_eval_mean": best_mean,
                     "best_eval_std": best_std,
                     "final_by_seed": " ".join(f"{r['seed']}:{f:.1f}" for r, f in
                                               zip(results, finals) if f is not None),
                     "steps": mean_std([r["summary"]["steps"] for r in results])[0],
                     "wall_seconds": mean_std([r["wall_seconds"] for r in results])[0]})
    return rows


def _pm(mean, std):
    return "—" if mean is None else f"{mean:.1f} ± {std:.1f}"


def table(rows):
    """The printed table: mean ± std over each configuration's finished seeds."""
    cells = [(r["configuration"], r["seeds"], _pm(r["final_mean"], r["final_std"]),
              _pm(r["best_eval_mean"], r["best_eval_std"]),
              "—" if r["steps"] is None else f"{r['steps']:,.0f}",
              "—" if r["wall_seconds"] is None else f"{r['wall_seconds']:.0f} s") for r in rows]
    widths = [max(len(row[i]) for row in [COLUMNS, *cells]) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(cell.ljust(width) if i == 0 else cell.rjust(width)
                               for i, (cell, width) in enumerate(zip(row, widths))).rstrip()
                     for row in [COLUMNS, *cells])


def write_summary(sweep_dir, state):
    """The table (printed, and SWEEP/summary.csv) and the comparison figure of the finished
    trials; returns the figure's path (None when no finished trial logged an episode)."""
    from keras_dqn import plotting
    rows = summary_rows(sweep_dir, state)
    with open(Path(sweep_dir) / "summary.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print("final test and best evaluation: mean ± std over the configuration's finished seeds")
    print(table(rows))
    print(f"table: {Path(sweep_dir) / 'summary.csv'}")
    groups = {}
    for index, configuration in enumerate(state["configurations"]):
        runs = [Path(sweep_dir) / t["name"] for t in state["trials"]
                if t["configuration"] == index and finished(sweep_dir, t)
                and plotting.read_log(Path(sweep_dir) / t["name"] / "log.csv")]
        if runs:
            groups[configuration["label"]] = runs
    if not groups:
        return None
    figure = plotting.sweep_figure(groups, Path(sweep_dir) / "comparison.png")
    print(f"figure: {figure}")
    return figure
