"""Report 003's test (`results_w_std`): play a checkpoint for N episodes, print mean ± std and
write the test figures and the scores.

    python -m car_racing results --load RUN/best.h5 [--episodes 100] [--last 100]

The report played 150 episodes and averaged the last 100 (`--episodes 150 --last 100`).
Evaluation plays whole episodes (no early stop unless `--set early_stop_in_eval=true`), with
epsilon_test (0 in the preset)."""
import argparse
import csv
import json
from pathlib import Path

import numpy as np

from keras_dqn import cli
from keras_dqn.car_racing.plot import test_figures
from keras_dqn.errors import UserError
from keras_dqn.evaluation import describe


def parse_args(argv, prog="python -m car_racing"):
    parser = argparse.ArgumentParser(prog=f"{prog} results", description=__doc__)
    parser.add_argument("--load", required=True, help="checkpoint .h5 to test")
    parser.add_argument("--episodes", type=int, default=100, help="test episodes (default 100)")
    parser.add_argument("--last", type=int, default=0,
                        help="report the mean ± std of the last N episodes (default: all)")
    parser.add_argument("--seed", type=int,
                        help="a run seed S: the test's tracks are seeded S + 1 (default: the run's)")
    parser.add_argument("--out", help="folder for the figures and scores (default: the checkpoint's)")
    parser.add_argument("--json", action="store_true", help="last stdout line: a JSON summary")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="change evaluation settings, e.g. epsilon_test=0.05")

    def error(message):
        raise UserError(f"{message} (see {prog} results --help)")
    parser.error = error
    args = parser.parse_args(argv)
    if args.episodes <= 0:
        raise UserError(f"--episodes {args.episodes}: must be at least 1")
    if not 0 <= args.last <= args.episodes:
        raise UserError(f"--last {args.last}: must be between 0 and --episodes ({args.episodes})")
    args.config, args.env, args.video, args.run_dir, args.steps, args.evaluate = (
        None, None, False, None, 0, args.episodes)
    return args


def results(argv, plugins, prog="python -m car_racing"):
    """The test of --load's checkpoint; `plugins` are the plug-ins its settings may name."""
    args = parse_args(argv, prog)
    out = Path(args.out) if args.out else Path(args.load).parent
    result, config = cli.evaluate_checkpoint(args, args.episodes, plugins, "car_racing")
    if not result["complete"]:  # a part of the test is not the test: nothing is written
        print(describe(result) + f"; nothing written to {out}")
        if args.json:
            print(json.dumps({**result, "env_id": config.env_id, "checkpoint": args.load}))
        return cli.STOPPED
    scores = np.asarray(result["scores"])
    kept = scores[-args.last:] if args.last else scores
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "test_scores.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["episode", "score"])
        writer.writerows(enumerate(scores.tolist(), 1))
    paths = test_figures(scores, out)
    which = f"the last {len(kept)} of {len(scores)}" if args.last else f"{len(scores)}"
    solved = "solved (>= 900)" if kept.mean() >= 900 else "not solved (900 needed)"
    print(f"{which} test episodes: {kept.mean():.1f} ± {kept.std():.1f} "
          f"(max {kept.max():.1f}, median {np.median(kept):.1f}, min {kept.min():.1f}); {solved}")
    for path in paths + [out / "test_scores.csv"]:
        print(path)
    if args.json:
        print(json.dumps({"mean": float(kept.mean()), "std": float(kept.std()),
                          "median": float(np.median(kept)), "min": float(kept.min()),
                          "max": float(kept.max()),
                          "episodes": len(kept), "played": len(scores), "complete": True,
                          "solved": bool(kept.mean() >= 900), "scores": scores.tolist(),
                          "env_id": config.env_id, "checkpoint": args.load}))
    return 0
