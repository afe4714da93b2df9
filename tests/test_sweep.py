"""`main.py sweep`: real sweeps on Ray Tune (started inside the process) of real CartPole runs,
stopped with SIGINT and kill -9 and resumed; its refusals before anything is written."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from argparse import Namespace

import numpy as np
import pytest

from tests.conftest import ROOT, run_here, run_main
from tests.test_cli import assert_user_error

TINY = ["learn_start=100", "final_eval_episodes=2", "checkpoint_every=500", "hidden_units=16",
        "plot_every=0", "tensorboard=0"]
CORES = len(os.sched_getaffinity(0))  # --cpus-per-trial CORES: one trial at a time
pytestmark = pytest.mark.xdist_group("ray")  # one Ray at a time: two local ones can race for a port


@pytest.mark.parametrize("args, fragment", [
    (["--grid", "learning_rate=1e-3,2e-3"], "need a budget: give --steps"),
    (["--config", "cartpole", "--grid", "lr=1", "--steps", "9"], "--grid lr: unknown setting"),
    (["--config", "cartpole", "--grid", "learning_rate", "--steps", "9"], "write KEY=V1,V2"),
    (["--config", "cartpole", "--grid", "learning_rate=1e-3,,2", "--steps", "9"], "none empty"),
    (["--config", "cartpole", "--grid", "learning_rate=-1,2", "--steps", "9"],
     "--grid learning_rate=-1: must be greater than 0"),
    (["--config", "cartpole", "--grid", "optimizer=adam,sgd", "--steps", "9"],
     "--grid optimizer=sgd: choose one of"),
    (["--config", "cartpole", "--grid", "discount_factor=0.5..1.5", "--samples", "2", "--steps",
      "9"], "--grid discount_factor=1.5: must be at most 1"),
    (["--config", "cartpole", "--grid", "learning_rate=log:1e-4..1e-2", "--steps", "9"],
     "give --samples N"),
    (["--config", "cartpole", "--grid", "learning_rate=1,2", "--samples", "2", "--steps", "9"],
     "it has none"),
    (["--config", "cartpole", "--grid", "batch_size=log:1..3", "--samples", "2", "--steps", "9"],
     "give int:A..B"),
    (["--config", "cartpole", "--grid", "learning_rate=log:0..1", "--samples", "2", "--steps",
      "9"], "low > 0"),
    (["--config", "cartpole", "--grid", "seed=1,2", "--steps", "9"], "give --seeds N"),
    (["--config", "cartpole", "--grid", "batch_size=8", "--set", "batch_size=4", "--steps", "9"],
     "both give batch_size"),
    (["--config", "cartpole", "--set", "epochs=0", "--steps", "9"], "epochs=0: must be greater"),
    (["--config", "cartpole", "--env", "Foo-v9", "--steps", "9"], "unknown environment id"),
    (["--config", "nope", "--steps", "9"], "unknown preset"),
    (["--config", "cartpole", "--seeds", "0", "--steps", "9"], "--seeds 0: must be at least 1"),
    (["--resume", "no/such/sweep"], "no sweep.json there"),
    (["--resume", ".", "--grid", "learning_rate=1"], "drop --grid"),
    (["--config", "cartpole", "--set", "seed=3", "--steps", "9"], "--set seed: each trial's"),
    (["--config", "cartpole", "--env", "Acrobot-v1", "--grid", "env_id=CartPole-v1,Acrobot-v1",
      "--steps", "9"], "both name the env"),
    (["--config", "cartpole", "--grid", "learning_rate=1e-3,0.001", "--steps", "9"],
     "are the same settings"),
    (["--config", "cartpole", "--grid", "n_step=int:1..2", "--samples", "3", "--steps", "9"],
     "fewer distinct configurations"),
    (["--config", "cartpole", "--env", "Pendulum-v1", "--steps", "9"], "discrete actions"),
    (["--config", "cartpole", "--grid", "frame_pool=1,2", "--steps", "9"], "for ALE games"),
    (["--config", "cartpole", "--set", "memory_size=10000000000", "--steps", "9"],
     "of replay memory"),
    (["--config", "cartpole", "--cpus-per-trial", "999", "--steps", "9"], "no trial would"),
])
def test_bad_sweep_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, fragment):
    result = run_here("sweep", *args, "--sweep-dir", tmp_path / "sweep", cwd=tmp_path) \
        if not args[0] == "--resume" else run_here("sweep", *args, cwd=tmp_path)
    assert_user_error(result, fragment)
    assert list(tmp_path.iterdir()) == []


def test_without_ray_it_names_the_extra_to_install(tmp_path):
    fake = tmp_path / "no_ray" / "ray"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named ray')\n")
    env = {**os.environ, "PYTHONPATH": str(fake.parent)}
    result = subprocess.run([sys.executable, str(ROOT / "main.py"), "sweep", "--config",
                             "cartpole", "--steps", "9", "--sweep-dir", str(tmp_path / "sweep")],
                            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert_user_error(result, 'pip install -e ".[sweep]"')
    assert not (tmp_path / "sweep").exists()


def plan(**given):
    from keras_dqn.sweep.plan import plan as make
    args = Namespace(**{**dict(config="cartpole", env=None, grid=[], samples=0, seeds=1, seed=0,
                               steps=100, set=[], cpus_per_trial=None), **given})
    return make(args, {}, "thesis", "keras_dqn", at_once=1)


def test_random_search_draws_each_configuration_once_within_its_ranges_for_all_its_seeds():
    state = plan(grid=["learning_rate=log:1e-4..1e-2", "n_step=int:1..3", "batch_size=32,64"],
                 samples=20, seeds=2, seed=5)
    configurations = [c["params"] for c in state["configurations"]]
    assert len(configurations) == 40 and len(state["trials"]) == 80
    rates = np.array([float(c["learning_rate"]) for c in configurations])
    assert rates.min() >= 1e-4 and rates.max() <= 1e-2 and len(set(rates)) == 40
    assert np.median(rates) < 2e-3  # log-uniform: the median near 1e-3, not near 5e-3
    assert {c["n_step"] for c in configurations} == {"1", "2", "3"}
    assert [c["batch_size"] for c in configurations[:4]] == ["32", "64", "32", "64"]
    for index, params in enumerate(configurations):
        trials = [t for t in state["trials"] if t["configuration"] == index]
        assert [t["seed"] for t in trials] == [5, 6]
        for trial in trials:
            sets = trial["argv"][trial["argv"].index("--set") + 1:]
            assert f"learning_rate={params['learning_rate']}" in sets and "max_steps=100" in sets
    assert plan(grid=["learning_rate=log:1e-4..1e-2", "n_step=int:1..3", "batch_size=32,64"],
                samples=20, seeds=2, seed=5) == state  # the same draws for the same --seed


def start_sweep(sweep_dir, *args):
    """The sweep in a process group of its own, as a terminal's foreground job is."""
    return subprocess.Popen([sys.executable, str(ROOT / "main.py"), "sweep", "--config",
                             "cartpole", "--sweep-dir", str(sweep_dir), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            start_new_session=True)


def wait_for(path, process, timeout=240):
    end = time.time() + timeout
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.time() < end, f"{path} never appeared"
        time.sleep(0.1)


def test_a_sweep_writes_ordinary_runs_a_table_and_a_figure_and_resume_plays_only_its_failure(
        tmp_path):
    sweep_dir = tmp_path / "sweep"
    args = ["sweep", "--config", "cartpole", "--grid", "learning_rate=1e-3,2e-3,1e30", "--steps",
            300, "--set", *TINY, "eval_every=150", "eval_episodes=2"]  # a CPU a trial
    result = run_main(*args, "--sweep-dir", sweep_dir, timeout=300)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    trials = sorted(p for p in sweep_dir.iterdir() if p.is_dir() and p.name[0].isdigit())
    assert [p.name for p in trials] == ["000_learning_rate=1e-3_seed=0",
                                        "001_learning_rate=2e-3_seed=0",
                                        "002_learning_rate=1e30_seed=0"]
    ran, failed = trials[:2], trials[2]
    for trial in ran:
        assert {"checkpoint.h5", "log.csv", "result.json", "output.log"} <= \
            {p.name for p in trial.iterdir()}
        assert json.loads((trial / "result.json").read_text())["summary"]["steps"] == 300
    assert ("trial 002_learning_rate=1e30_seed=0: did not finish (exit 1: error: non-finite "
            "loss") in result.stdout
    assert result.stderr.strip().splitlines()[-1].startswith("sweep did not finish every trial")
    assert not (failed / "result.json").exists()
    with open(sweep_dir / "summary.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["learning_rate"], r["seeds"]) for r in rows] == [
        ("1e-3", "1/1"), ("2e-3", "1/1"), ("1e30", "0/1")]
    assert [rows[2][k] for k in ("final_mean", "best_eval_mean", "final_by_seed")] == [""] * 3
    for row, trial in zip(rows, ran):
        summary = json.loads((trial / "result.json").read_text())["summary"]
        assert float(row["final_mean"]) == pytest.approx(summary["final_eval"]["mean"])
        assert float(row["best_eval_mean"]) == pytest.approx(summary["best_eval"])
        assert summary["best_eval"] == max(float(p.name.split("_")[0])
                                           for p in trial.glob("*_best.h5"))
    assert (sweep_dir / "comparison.png").stat().st_size > 1000
    assert "learning_rate=2e-3" in result.stdout and "1/1" in result.stdout
    tested = run_here("--load", ran[1] / "checkpoint.h5", "--evaluate", 1)  # an ordinary run
    assert tested.returncode == 0 and "learning_rate" not in tested.stderr, tested.stderr
    done = [(t / "attempts.json").read_text() for t in ran]
    assert all(len(json.loads(attempts)) == 1 for attempts in done)  # each played once
    again = run_main("sweep", "--resume", sweep_dir, timeout=300)
    assert again.returncode == 1 and "1 to play" in again.stdout, again.stdout + again.stderr
    assert len(json.loads((failed / "attempts.json").read_text())) == 2
    assert [(t / "attempts.json").read_text() for t in ran] == done  # not played again


def test_a_sweep_killed_after_its_first_trial_resumes_without_rerunning_it(tmp_path):
    sweep_dir = tmp_path / "sweep"
    process = start_sweep(sweep_dir, "--grid", "max_steps=300,4000", "--set", *TINY,
                          "--cpus-per-trial", CORES)
    first, second = sweep_dir / "000_max_steps=300_seed=0", sweep_dir / "001_max_steps=4000_seed=0"
    wait_for(second / "checkpoint.h5", process)  # at step 500 of 4,000: seconds from its end
    process.send_signal(signal.SIGKILL)
    process.communicate()
    done = (first / "result.json").read_text(), (first / "result.json").stat().st_mtime_ns
    assert not (second / "result.json").exists()
    resumed = run_main("sweep", "--resume", sweep_dir, timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "1 to play" in resumed.stdout
    assert ((first / "result.json").read_text(), (first / "result.json").stat().st_mtime_ns) == done
    commands = [line for line in (first / "output.log").read_text().splitlines()
                if line.startswith("$ ")]
    assert len(commands) == 1  # never rerun
    log = (second / "output.log").read_text()
    assert f"--load {(second / 'checkpoint.h5').resolve()}" in log and "resumed " in log
    assert json.loads((second / "result.json").read_text())["summary"]["steps"] == 4000
    attempts = json.loads((second / "attempts.json").read_text())
    assert len(attempts) == 2 and attempts[0]["exit"] is None and attempts[1]["exit"] == 0


def test_ctrl_c_stops_a_sweep_its_running_trial_checkpoints_and_resume_finishes_it(tmp_path):
    sweep_dir = tmp_path / "sweep"
    process = start_sweep(sweep_dir, "--grid", "max_steps=4000", "--set", *TINY,  # one trial
                          "--cpus-per-trial", CORES)
    trial = sweep_dir / "000_max_steps=4000_seed=0"
    wait_for(trial / "checkpoint.h5", process)
    os.killpg(process.pid, signal.SIGINT)  # Ctrl-C: the whole foreground job
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, out + err
    assert err.strip().splitlines()[-1].endswith(f"sweep --resume {sweep_dir.resolve()}")
    resumed = run_main("sweep", "--resume", sweep_dir, timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    stopped, resumed_log = (trial / "output.log").read_text().split("\n$ ")
    assert "SIGTERM: saving a checkpoint and stopping" in stopped  # the stop saved its progress
    step = stopped.rsplit("checkpoint.h5 (step ", 1)[1].split(" ")[0].rstrip(",")
    assert f"resumed {(trial / 'checkpoint.h5').resolve()}: step {step}," in resumed_log


def test_a_trial_stopped_before_its_first_checkpoint_starts_again_and_keeps_what_it_left(
        tmp_path):
    from keras_dqn.sweep.trial import attempt_argv
    folder = tmp_path / "000_x_seed=0"
    folder.mkdir()
    (folder / "log.csv").write_text("episode\n")
    (folder / "output.log").write_text("$ ...\n")
    trial = {"argv": ["--config", "cartpole"]}
    assert attempt_argv(folder, trial) == ["--config", "cartpole", "--run-dir", str(folder)]
    assert (folder / "unfinished-1" / "log.csv").read_text() == "episode\n"
    assert (folder / "output.log").exists() and not (folder / "log.csv").exists()
    (folder / "log.csv").write_text("again\n")
    attempt_argv(folder, trial)
    assert (folder / "unfinished-2" / "log.csv").read_text() == "again\n"
    assert (folder / "unfinished-1" / "log.csv").exists()
    (folder / "checkpoint.h5").write_text("")
    assert attempt_argv(folder, trial) == ["--load", str(folder / "checkpoint.h5")]


def test_repeated_grid_and_set_flags_add_up():
    from keras_dqn.sweep.command import parse_args
    args = parse_args(["--grid", "a=1,2", "--set", "x=1", "--grid", "b=3", "--set", "y=2"],
                      "thesis", "main.py sweep")
    assert args.grid == ["a=1,2", "b=3"] and args.set == ["x=1", "y=2"]


def test_a_sweep_on_windows_is_one_line(monkeypatch, tmp_path):
    """Sweeps lock with POSIX flocks: on Windows the command says so, exit 2, before it plans
    or makes anything (the package imports there all the same: fcntl is imported lazily)."""
    import importlib
    command = importlib.import_module("keras_dqn.sweep.command")  # the module, not its function
    monkeypatch.setattr(command, "POSIX_LOCKS", False)  # as sys.platform "win32" sets it
    assert_user_error(run_here("sweep", "--config", "cartpole", "--seeds", "2", cwd=tmp_path),
                      "POSIX file locks", "WSL")
    assert not list(tmp_path.iterdir())
