"""The command line, run as a user runs it: real envs, real files, fresh processes."""
import csv
import json

import pytest

from tests.conftest import run_main


def assert_user_error(result, *fragments):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


@pytest.mark.parametrize("args, fragment", [
    (["--env", "MsPacman-v9"], "unknown environment id"),
    (["--env", ""], "no environment id"),
    (["--env", "Pendulum-v1", "--config", "cartpole"], "discrete actions"),
    (["--config", "nope"], "unknown preset"),
    (["--set", "learning_rate=0"], "must be greater than 0"),
    (["--set", "batch_size=-4"], "must be greater than 0"),
    (["--set", "discount_factor=1.5"], "between 0 and 1"),
    (["--set", "warp=9"], "unknown setting"),
    (["--set", "batch_size=abc"], "expected int"),
    (["--steps", "-1"], "must not be negative"),
    (["--evaluate", "3"], "needs --load"),
    (["--load", "no/such/checkpoint.h5"], "no such checkpoint"),
    (["--config", "cartpole", "--set", "memory_size=100000000000"], "is free"),
])
def test_bad_input_is_one_line_and_exit_2(args, fragment):
    assert_user_error(run_main(*args), fragment)


def test_unwritable_run_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_user_error(run_main("--config", "cartpole", "--run-dir", blocker / "run"),
                      "not writable")


def test_bad_checkpoint_files_change_nothing(tmp_path):
    text = tmp_path / "checkpoint.h5"
    text.write_text("not hdf5")
    assert_user_error(run_main("--load", text, "--steps", "10"), "not a readable HDF5")
    assert text.read_text() == "not hdf5"


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("cartpole")
    result = run_main("--config", "cartpole", "--steps", "1500", "--seed", "0",
                      "--run-dir", run_dir, "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    return run_dir, result


def test_cartpole_smoke_writes_checkpoint_log_and_plots(cartpole_run):
    run_dir, result = cartpole_run
    for name in ("checkpoint.h5", "checkpoint.replay.npz", "log.csv", "train_plot.png",
                 "average_plot.png"):
        assert (run_dir / name).exists(), name
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 1500
    with open(run_dir / "log.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert int(rows[-1]["episode"]) == summary["episodes"] == len(rows)
    assert "Traceback" not in result.stderr and "oneDNN" not in result.stderr


def test_resume_continues_counters_epsilon_and_log(cartpole_run):
    run_dir, first = cartpole_run
    before = json.loads(first.stdout.strip().splitlines()[-1])
    result = run_main("--load", run_dir / "checkpoint.h5", "--steps", "500", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "replay memory restored: 1,500 transitions" in result.stdout
    after = json.loads(result.stdout.strip().splitlines()[-1])
    assert after["steps"] == before["steps"] + 500
    assert after["training_count"] == before["training_count"] + 500
    assert after["epsilon"] < before["epsilon"]
    with open(run_dir / "log.csv") as handle:
        episodes = [int(r["episode"]) for r in csv.DictReader(handle)]
    assert episodes == list(range(1, after["episodes"] + 1))


def test_evaluate_json_and_plot_command(cartpole_run):
    run_dir, _ = cartpole_run
    result = run_main("--load", run_dir / "checkpoint.h5", "--evaluate", "3", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 3 and len(summary["scores"]) == 3
    assert {"mean", "std"} <= set(summary)
    assert " ± " in result.stdout
    (run_dir / "train_plot.png").unlink()
    plotted = run_main("plot", run_dir)
    assert plotted.returncode == 0 and (run_dir / "train_plot.png").exists()
    assert_user_error(run_main("plot", run_dir / "nothing"), "no log.csv")


def test_checkpoint_of_another_env_is_refused(cartpole_run):
    run_dir, _ = cartpole_run
    assert_user_error(run_main("--load", run_dir / "checkpoint.h5", "--env", "Acrobot-v1",
                               "--evaluate", "1"), "(4,)", "(6,)")


def test_ms_pacman_smoke_and_resume(tmp_path):
    result = run_main("--steps", "300", "--seed", "1", "--run-dir", tmp_path,
                      "--set", "learn_start=100", "checkpoint_every=200")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "using ALE/MsPacman-v5 with frameskip=4, repeat_action_probability=0" in result.stdout
    assert "replay memory: 1,024 transitions" in result.stdout
    for name in ("checkpoint.h5", "preprocessed.png", "log.csv"):
        assert (tmp_path / name).exists(), name
    resumed = run_main("--load", tmp_path / "checkpoint.h5", "--steps", "100", "--json")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] == 400


def test_ctrl_c_saves_a_checkpoint_and_exits_0(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import ROOT
    process = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "--config", "cartpole",
                                "--run-dir", str(tmp_path), "--seed", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    for line in process.stdout:
        if line.startswith("Eps: 20 ") or time.time() > deadline:
            break
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, err[-2000:]
    assert "SIGINT: saving a checkpoint" in out
    assert (tmp_path / "checkpoint.h5").exists()
    resumed = run_main("--load", tmp_path / "checkpoint.h5", "--evaluate", "1")
    assert resumed.returncode == 0, resumed.stderr[-2000:]


def test_video_without_moviepy_is_a_user_error():
    import importlib.util
    if importlib.util.find_spec("moviepy") is not None:
        pytest.skip("moviepy is installed here")
    assert_user_error(run_main("--config", "cartpole", "--video", "--steps", "10"),
                      "needs moviepy")


def test_a_refused_start_leaves_no_empty_run_folder(tmp_path):
    run_dir = tmp_path / "new-run"
    assert_user_error(run_main("--env", "Pendulum-v1", "--config", "cartpole", "--run-dir",
                               run_dir), "discrete actions")
    assert not run_dir.exists()
