"""Issue 41's lever screening: each variant of a preset on each seed at one budget, run one
after another, each run resumed from its checkpoint when a stop (Ctrl-C, SIGTERM, the end of a
session) cut it short, then each variant's seeds reported as seeds_summary.py does (each seed's
final test, the mean, the median, the interquartile mean with a 95 % bootstrap interval), and
beside it the mean score of each run's last training games (log.csv, at the run's exploration),
the figure Dopamine's curves plot: a run's test at epsilon 0.001 is nearly one trajectory, its
last games are many.

    python bench/screen_levers.py --config atari100k --steps 50000 --seeds 0 1 2 \\
        --variant base= --variant dopamine="epsilon_warmup=1600 augment_intensity=0.05"
    # the same command again goes on where it stopped; --report prints the table, runs nothing
    # (--figure F.png draws each variant's seeds too; --scores F.json keeps the figures)

A variant is NAME=SETTINGS, SETTINGS the `--set KEY=VALUE` items of its runs (none: the preset
as it is). Each run is `main.py --config C --seed S --run-dir OUT/NAME/seed_S --json --set
max_steps=STEPS checkpoint_every=K ...`, its --json output in OUT/NAME/seed_S.json; a run whose
last output holds a complete final test is done, one with a checkpoint is resumed (`--load`),
and a folder with neither (a run killed before its first checkpoint) is moved aside, not
deleted, and the run starts again.

Run folders are outputs and are not committed, so they do not outlive the machine they ran on;
a screening that spans sittings on several machines keeps its finished runs' figures in a score
file (`--scores`, a small JSON in the repo, as BBF and Dopamine publish theirs): every done run
the command runs or finds goes into it, with the CPU of the machine that ran it (--report
writes nothing); what it holds is never rewritten, a seed it holds is not run again
(take its entry out to run it again), and the report takes it from there, marked so, where its
run folder is gone.
"""
import argparse
import csv
import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import seeds_summary  # noqa: E402
from bench_limit import cpu_model  # noqa: E402

MAIN = HERE.parent / "main.py"
KEEP_SEEDS = 3  # issue 41's rule: a lever is kept when better on the mean of at least 3 seeds


def variant(text):
    name, sep, settings = text.partition("=")
    if not sep or not name or name.startswith(".") or "/" in name or not all(
            "=" in item for item in settings.split()):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give NAME=SETTINGS, e.g. base= or warm=\"epsilon_warmup=1600\"")
    return name, settings.split()


def parse(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="atari100k", help="the preset every run starts from")
    parser.add_argument("--steps", type=int, default=50_000, help="each run's budget (agent steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variant", type=variant, action="append", dest="variants",
                        metavar="NAME=SETTINGS", help="repeat for each variant")
    parser.add_argument("--common", default="", metavar="SETTINGS",
                        help="--set items every run takes (e.g. final_eval_episodes=10)")
    parser.add_argument("--checkpoint-every", type=int, default=10_000,
                        help="agent steps between checkpoints, the most a killed run loses")
    parser.add_argument("--out", type=Path, default=HERE / "out" / "screen")
    parser.add_argument("--last-games", type=int, default=20, metavar="N",
                        help="the report's training score: the mean of each run's last N games")
    parser.add_argument("--report", action="store_true", help="the table only; run nothing")
    parser.add_argument("--figure", type=Path, metavar="PNG",
                        help="also draw each variant's seeds (test and training score) there")
    parser.add_argument("--scores", type=Path, metavar="JSON",
                        help="the score file: each done run's figures are kept there, and a seed "
                             "whose run folder is gone is reported from it")
    args = parser.parse_args(argv)
    if not args.variants:
        parser.error("name at least one --variant NAME=SETTINGS (base= is the preset as it is)")
    if len({name for name, _ in args.variants}) < len(args.variants):
        parser.error("two variants share a name: give each its own")
    if args.steps <= 0 or args.checkpoint_every <= 0 or args.last_games <= 0:
        parser.error("--steps, --checkpoint-every and --last-games must be positive")
    for option, path in (("--figure", args.figure), ("--scores", args.scores)):
        if path and not path.parent.is_dir():
            parser.error(f"{option} {path}: there is no folder {path.parent}; make it first or "
                         f"give another path")
    return args


def result(out_file):
    """The run's final test from its last --json output, or None while it is not done."""
    return seeds_summary.read_test(out_file)[0]


def training_score(run_dir, games):
    """The mean score of the run's last `games` training games (its log.csv), None without one."""
    try:
        with open(Path(run_dir) / "log.csv", newline="") as handle:
            scores = [float(row["score"]) for row in csv.DictReader(handle)]
    except (OSError, KeyError, TypeError, ValueError, csv.Error):
        return None
    return float(np.mean(scores[-games:])) if scores else None


def over_seeds(values):
    """The mean, median and IQM of per-seed figures, with the IQM's 95 % bootstrap interval."""
    values = np.array(values)
    low, high = seeds_summary.bootstrap(values, seeds_summary.iqm)
    few = f" (under {KEEP_SEEDS} seeds: this decides nothing)" if len(values) < KEEP_SEEDS else ""
    return (f"{len(values)} seeds{few}: mean {values.mean():.1f}, median "
            f"{np.median(values):.1f}, IQM {seeds_summary.iqm(values):.1f} (95 % bootstrap "
            f"{low:.1f} to {high:.1f})")


def command(args, name, settings, seed):
    """The next invocation of one run: None when it is done."""
    run_dir, out_file = args.out / name / f"seed_{seed}", args.out / name / f"seed_{seed}.json"
    if result(out_file):
        return None
    if (run_dir / "checkpoint.h5").exists():
        return [sys.executable, str(MAIN), "--load", str(run_dir / "checkpoint.h5"), "--json"]
    if run_dir.exists():
        aside = next(run_dir.with_name(f"{run_dir.name}.lost-{i}") for i in range(1, 10_000)
                     if not run_dir.with_name(f"{run_dir.name}.lost-{i}").exists())
        run_dir.rename(aside)
        print(f"{run_dir}: no checkpoint (killed before its first); moved to {aside.name}, "
              f"starting it again", flush=True)
    return [sys.executable, str(MAIN), "--config", args.config, "--seed", str(seed),
            "--run-dir", str(run_dir), "--json", "--set", f"max_steps={args.steps}",
            f"checkpoint_every={args.checkpoint_every}", *args.common.split(), *settings]


def screening(args):
    """What every run of a score file shares; a variant's own settings are kept with its runs."""
    return {"config": args.config, "steps": args.steps, "common": args.common.split()}


def recorded(args, name, settings):
    """What a variant's runs were started with; a later call that differs is refused, since a
    resumed run keeps its checkpoint's settings and the report would mix two screenings."""
    return {**screening(args), "checkpoint_every": args.checkpoint_every, "settings": settings}


def check_recorded(args, write):
    for name, settings in args.variants:
        path, wanted = args.out / name / "settings.json", recorded(args, name, settings)
        if path.exists():
            before = json.loads(path.read_text())
            if before != wanted:
                print(f"{path.parent}: screened with {before}, not {wanted}: run it as it was, "
                      f"or give another --out", file=sys.stderr)
                sys.exit(2)
        elif write:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(wanted) + "\n")


def number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def checked(run):
    """A score file's run as read, or ValueError saying it is not one."""
    if not (isinstance(run, dict) and isinstance(run.get("variant"), str)
            and type(run.get("seed")) is int and isinstance(run.get("settings"), list)
            and isinstance(run.get("test"), dict)
            and all(number(run["test"].get(key)) for key in ("mean", "std", "episodes"))
            and (run.get("training") is None or number(run["training"]))
            and (run.get("last_games") is None or type(run["last_games"]) is int)):
        raise ValueError(f"not a run (variant, seed, settings, test's mean, std and episodes, "
                         f"training, last_games): {json.dumps(run)[:120]}")
    return run


def read_scores(args):
    """The score file's runs, {(variant, seed): run}, {} without a file; one line and exit 2 when
    it is not a score file or holds another screening (it is left as it is)."""
    if not args.scores or not args.scores.exists():
        return {}
    try:
        held, runs = json.loads(args.scores.read_text()), {}
        for run in map(checked, held["runs"]):
            if (run["variant"], run["seed"]) in runs:
                raise ValueError(f"seed {run['seed']} of {run['variant']!r} is in it twice")
            runs[(run["variant"], run["seed"])] = run
        same = held["screening"] == screening(args)
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as error:
        print(f"--scores {args.scores}: not a score file ({type(error).__name__}: {error}); "
              f"give the file this command wrote, or a new path", file=sys.stderr)
        sys.exit(2)
    if not same:
        print(f"--scores {args.scores}: holds the screening {held['screening']}, not "
              f"{screening(args)}: give that screening's command, or another --scores",
              file=sys.stderr)
        sys.exit(2)
    for name, settings in args.variants:
        other = next((run["settings"] for (variant_name, _), run in runs.items()
                      if variant_name == name and run["settings"] != settings), None)
        if other is not None:
            print(f"--scores {args.scores}: its variant {name!r} ran with {other}, not "
                  f"{settings}: give it another name, or another --scores", file=sys.stderr)
            sys.exit(2)
    return runs


def keep_scores(args, kept):
    """Add to kept, and to the score file, each done run here that it does not hold yet (what it
    holds is never rewritten); the file written whole to a side file first, so a kill leaves the
    old one."""
    if not args.scores:
        return
    new = {(name, seed): (settings, result(args.out / name / f"seed_{seed}.json"))
           for name, settings in args.variants for seed in args.seeds if (name, seed) not in kept}
    new = {key: value for key, value in new.items() if value[1]}
    if not new:
        return
    for (name, seed), (settings, test) in new.items():
        trained = training_score(args.out / name / f"seed_{seed}", args.last_games)
        kept[(name, seed)] = {
            "variant": name, "settings": settings, "seed": seed,
            "test": {key: test[key] for key in ("mean", "std", "episodes")},
            "last_games": args.last_games if trained is not None else None, "training": trained,
            "cpu": cpu_model(), "source": f"run folder {args.out / name / f'seed_{seed}'}"}
    ordered = sorted(kept.values(), key=lambda run: (run["variant"], run["seed"]))
    side = args.scores.with_name(args.scores.name + ".part")
    try:
        side.write_text(json.dumps({"screening": screening(args), "runs": ordered}, indent=1)
                        + "\n")
        side.replace(args.scores)
    except OSError as error:
        print(f"--scores {args.scores}: could not write it ({error}); the runs' figures are in "
              f"their folders: run the same command again once it can be written",
              file=sys.stderr)
        sys.exit(1)


def seeds_of(args, name, kept):
    """{seed: (test, training score or None, from the score file)} of a variant's done seeds:
    its run folder where it is here, else the score file's figures."""
    seeds = {}
    for seed in args.seeds:
        test = result(args.out / name / f"seed_{seed}.json")
        if test:
            trained = training_score(args.out / name / f"seed_{seed}", args.last_games)
            seeds[seed] = test, trained, False
        elif (name, seed) in kept:
            run = kept[(name, seed)]
            trained = run["training"] if run.get("last_games") == args.last_games else None
            seeds[seed] = run["test"], trained, True
    return seeds


def die_with_parent():
    """In the child: SIGTERM (a checkpoint) when the screening process dies, even by SIGKILL,
    so no run goes on writing unwatched (Linux; elsewhere the run finishes on its own)."""
    try:
        import ctypes
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class Stop:
    """Ctrl-C, SIGTERM or SIGHUP: passed on as it came to the run in progress (the first
    checkpoints it, a second Ctrl-C stops it at once), then no more runs."""

    def __init__(self):
        self.signum, self.child = None, None
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(signum, self)

    def __call__(self, signum, frame):
        self.signum = signum
        self.forward()

    def forward(self):
        if self.signum and self.child is not None and self.child.poll() is None:
            self.child.send_signal(signal.SIGINT if self.signum == signal.SIGINT
                                   else signal.SIGTERM)


def run_one(stop, argv, out_file):
    """main.py's exit code; its --json output replaces out_file unless it refused to start."""
    part = out_file.with_name(out_file.name + ".part")
    with open(part, "w") as out:
        # its own session: a terminal's Ctrl-C reaches the run once, through Stop
        stop.child = subprocess.Popen(argv, stdout=out, start_new_session=True,
                                      preexec_fn=die_with_parent)
        stop.forward()  # a signal that came before the child was known
        code = stop.child.wait()
    if code == 2:
        part.unlink()
    else:
        part.replace(out_file)
    return code


def run_all(args, kept):
    stop = Stop()
    check_recorded(args, write=True)
    keep_scores(args, kept)  # runs done before the score file was named
    for seed in args.seeds:  # seed-major: a stopped screening has every variant on its seeds
        for name, settings in args.variants:
            if (name, seed) in kept:
                continue  # done, here or on a machine whose run folder is gone
            argv = command(args, name, settings, seed)
            if argv is None:
                continue
            if stop.signum:
                return 130
            out_file = args.out / name / f"seed_{seed}.json"
            print(f"{name}, seed {seed}: {' '.join(argv[1:])}", flush=True)
            code = run_one(stop, argv, out_file)
            if code == 2:
                print(f"{name}, seed {seed}: main.py refused the run (its line above)",
                      file=sys.stderr)
                return 2
            if stop.signum or code:
                print(f"stopped ({name}, seed {seed}, exit {code}): run the same command again "
                      f"to go on", file=sys.stderr)
                return 130 if stop.signum else 1
            if not result(out_file):
                print(f"{name}, seed {seed}: main.py ended without a complete final test (a "
                      f"preset with final_eval_episodes=0, or a run stopped from outside): give "
                      f"it --common final_eval_episodes=N, or run the same command again",
                      file=sys.stderr)
                return 1
            keep_scores(args, kept)
    return 0


def report(args, kept):
    print(f"{args.config}, {args.steps:,} agent steps, seeds {' '.join(map(str, args.seeds))}")
    for name, settings in args.variants:
        seeds = seeds_of(args, name, kept)
        each = ", ".join(f"{test['mean']:.1f} ± {test['std']:.1f} (seed {seed}"
                         f"{', score file' if filed else ''})"
                         for seed, (test, _, filed) in seeds.items())
        pending = [str(seed) for seed in args.seeds if seed not in seeds]
        line = f"{name} [{' '.join(settings) or 'the preset'}]: {each or 'no seed done'}"
        if len(seeds) > 1:
            line += "; " + over_seeds([test["mean"] for test, _, _ in seeds.values()])
        print(line + (f"; not done: seed {', '.join(pending)}" if pending else ""))
        # only the done runs: a run in progress has not played its last games yet
        trained = {seed: score for seed, (_, score, _) in seeds.items() if score is not None}
        if trained:
            each = ", ".join(f"{score:.1f} (seed {seed})" for seed, score in trained.items())
            line = f"  training, its last {args.last_games} games: {each}"
            print(line + ("; " + over_seeds(list(trained.values())) if len(trained) > 1 else ""))


def figure(args, path, kept):
    """Each variant's done seeds, their tests (dots) and training scores (crosses), and the mean
    of each (a bar); the seeds' spread, which one seed's figure hides, is the point."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(args.variants), 3.4))
    for x, (name, _) in enumerate(args.variants):
        seeds = seeds_of(args, name, kept).values()
        tested = [test["mean"] for test, _, _ in seeds]
        trained = [score for _, score, _ in seeds if score is not None]
        for offset, values, marker, color, label in (
                (-0.12, tested, "o", "C0", "final test"),
                (0.12, trained, "x", "C1", f"last {args.last_games} training games")):
            if values:
                ax.scatter([x + offset] * len(values), values, marker=marker, color=color,
                           label=label if x == 0 else None)
                ax.hlines(np.mean(values), x + offset - 0.1, x + offset + 0.1, color=color)
    ax.set_xticks(range(len(args.variants)), [name for name, _ in args.variants])
    ax.set_ylabel("score (each seed; a bar: their mean)")
    ax.set_title(f"{args.config}, {args.steps:,} agent steps", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None):
    args = parse(argv)
    kept = read_scores(args)  # a wrong score file is refused before any run
    if args.report:
        check_recorded(args, write=False)
    code = 0 if args.report else run_all(args, kept)
    report(args, kept)
    if args.figure:
        print(figure(args, args.figure, kept))
    return code


if __name__ == "__main__":
    sys.exit(main())
