"""Train, resume, evaluate and plot a Deep Q-Network agent (the thesis's main.py).

    python main.py                                  # the thesis's run on Ms. Pac-Man
    python main.py --steps 2000                     # 2,000 env steps, then checkpoint
    python main.py --load checkpoints/RUN/checkpoint.h5 --steps 1000   # continue it
    python main.py --load checkpoints/RUN/checkpoint.h5 --evaluate 10  # test it
    python main.py plot checkpoints/RUN             # redraw the plots from log.csv
    python main.py plot RUN_A RUN_B RUN_C --out seeds.png   # mean and spread of several runs
    python main.py --config car_racing              # report 003 (also: python -m car_racing)
    python main.py sweep --config mountain_car --grid learning_rate=4e-3,1e-3 --seeds 3

The command line itself is `cli.py`; the thesis's own names are importable from here.
"""
import importlib
import sys

try:  # Ctrl-C while the imports run (seconds on a slow machine) is one line too
    import cli
    from evaluation import evaluate  # noqa: F401  (the thesis's names live here too)
    from preprocessing import preprocess, shift  # noqa: F401
except KeyboardInterrupt:
    if __name__ != "__main__":
        raise
    print("stopped during start-up (interrupted); nothing was written", file=sys.stderr)
    sys.exit(130)

# The report packages this command knows, by report name: each is imported only when its
# preset is named (`--config car_racing`) or its checkpoint loaded, so the core never
# imports a report and a report never imports this file.
REPORT_PACKAGES = {"car_racing": "car_racing"}


def _lazy(package):
    return lambda: importlib.import_module(package).REPORT


REPORTS = {name: _lazy(package) for name, package in REPORT_PACKAGES.items()}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sweep"]:  # Ray Tune plays the trials, each `python -m main ...`
        import sweep
        return sweep.main(argv[1:], REPORTS, "thesis", "main")
    return cli.main(argv, REPORTS)


if __name__ == "__main__":
    sys.exit(main())
