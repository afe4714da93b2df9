"""`python -m car_racing` (a checkout) or `python -m keras_dqn.car_racing` (an installed copy):
report 003's DQN on CarRacing-v3.

    python -m car_racing [--steps N] [main.py options]    train with the car_racing preset
    python -m car_racing --load RUN/checkpoint.h5 ...     resume, or --evaluate N
    python -m car_racing results --load RUN/best.h5       the report's 100-episode test
    python -m car_racing plot RUN [RUN ...] [--out F] [--by steps]   training figure; several: comparison
    python -m car_racing sweep --grid KEY=V1,V2 --seeds N  configurations and seeds on Ray Tune
"""
import argparse
import sys
from pathlib import Path

from keras_dqn import cli
from keras_dqn.car_racing import PLUGIN
from keras_dqn.car_racing.plot import compare_figure, training_figure
from keras_dqn.car_racing.results import results
from keras_dqn.errors import UserError

USAGE = __doc__.split("\n\n", 1)[1].rstrip()


PLUGINS = {PLUGIN.name: PLUGIN}


def plot(argv, prog="python -m car_racing"):
    parser = argparse.ArgumentParser(prog=f"{prog} plot")
    parser.add_argument("runs", nargs="+", help="run folders (with log.csv)")
    parser.add_argument("--out", help="comparison figure path (default compare.png here)")
    parser.add_argument("--by", choices=("episode", "steps"), default="episode",
                        help="the comparison's x axis: episode (figure 31) or agent steps")

    def error(message):
        raise UserError(f"{message} (see {prog} plot --help)")
    parser.error = error
    args = parser.parse_args(argv)
    if args.by == "steps" and len(args.runs) < 2:
        raise UserError("--by steps is the comparison's axis: give two or more run folders")
    if args.out and len(args.runs) < 2:
        raise UserError("--out names the comparison figure: give two or more run folders "
                        "(one run's figure is RUN/car_training.png)")
    for run in args.runs:
        if not (Path(run) / "log.csv").exists():
            raise UserError(f"{run}: no log.csv there; give a run folder made by training")
    for run in args.runs:
        for path in training_figure(run):
            print(path)
    if len(args.runs) > 1:
        print(compare_figure(args.runs, args.out or "compare.png", args.by))
    return 0


def main(argv, prog="python -m keras_dqn.car_racing"):
    if argv[:1] == ["results"]:
        return cli.guarded(lambda: results(argv[1:], PLUGINS, prog))
    if argv[:1] == ["plot"]:
        return cli.guarded(lambda: plot(argv[1:], prog))
    if argv[:1] == ["sweep"]:
        from keras_dqn import sweep
        return sweep.main(argv[1:], PLUGINS, "car_racing", "keras_dqn.car_racing",
                          f"{prog} sweep")
    return cli.main(argv, PLUGINS, prog=prog, epilog=USAGE.replace("python -m car_racing", prog),
                    default_preset="car_racing")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
