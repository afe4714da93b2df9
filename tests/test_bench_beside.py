"""bench/bench_beside.py: a real CartPole loop alone and beside a real load, the load stopped
after each run and on SIGTERM, --env reaching the loop and not the load, and the refusals."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT

BENCH = [sys.executable, str(ROOT / "bench" / "bench_beside.py"), "--preset", "cartpole",
         "--steps", "300", "--learn-start", "100"]


def run(*extra):
    return subprocess.run([*BENCH, *extra], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


SPINNER = """import os, sys, time
folder = sys.argv[1]
with open(os.path.join(folder, "pids"), "a") as pids:
    pids.write(f"{os.getpid()}\\n")
with open(os.path.join(folder, "env"), "w") as env:
    env.write(repr(dict(os.environ)))
while True:
    with open(os.path.join(folder, "beat.part"), "w") as beat:
        beat.write(repr(time.time()))
    os.replace(os.path.join(folder, "beat.part"), os.path.join(folder, "beat"))
"""


def spinner(folder):
    """A load of two processes (a shell and its child): each writes its pid, the child its
    environment and then, as it spins, the time."""
    (folder / "spin.py").write_text(SPINNER)
    return f"{sys.executable} {folder / 'spin.py'} {folder} & echo $$ >> {folder / 'pids'}; wait"


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as stat:  # a zombie is gone for our purpose
        return stat.read().split(")")[-1].split()[0] != "Z"


@pytest.fixture
def load(tmp_path):
    """The spinner's command; whatever of it is left is killed after the test."""
    yield spinner(tmp_path)
    for pid in (int(line) for line in (tmp_path / "pids").read_text().split()) if (
            tmp_path / "pids").exists() else ():
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def pids_gone(folder, within=10):
    started = [int(line) for line in (folder / "pids").read_text().split()]
    deadline = time.time() + within
    while any(map(alive, started)) and time.time() < deadline:
        time.sleep(0.1)
    return len(started) == 2 and not any(map(alive, started))


def test_the_loop_alone_and_beside_a_load_that_runs_through_it_and_is_stopped_after(
        tmp_path, load):
    done = run("--repeats", "1", "--warmup", "1", "--load", load, "--env", "BESIDE_ONLY=1",
               "--json")
    ended = time.time()
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    (alone,), (beside,) = result["alone"], result["beside"]
    for row in (alone, beside):
        assert row["steps_per_s"] > 0 and 0 < row["cores"] <= os.cpu_count() + 0.1
        assert row["steps_per_cpu_s"] == pytest.approx(row["steps_per_s"] / row["cores"])
    assert result["medians"]["beside"]["steps_per_s"] == beside["steps_per_s"]
    assert "beside 1:" in done.stdout and "medians: alone" in done.stdout
    # the load spun until the loop ended (the bench prints and exits right after) ...
    gap = ended - float((tmp_path / "beat").read_text())
    assert gap < 4
    # ... and was stopped, both processes; --env reached the loop only
    assert pids_gone(tmp_path), "the load's processes outlived the bench"
    assert "BESIDE_ONLY" not in (tmp_path / "env").read_text()


def test_env_reaches_the_loop():
    done = run("--repeats", "1", "--warmup", "0", "--load", "sleep 30", "--env",
               "KERAS_BACKEND=no-such-backend")
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: alone: main.py exited") and "no-such-backend" in last


def test_sigterm_stops_the_bench_and_its_load(tmp_path, load):
    bench = subprocess.Popen([*BENCH, "--repeats", "1", "--warmup", "60", "--load", load],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.time() + 120
    while not (tmp_path / "beat").exists() and time.time() < deadline:
        time.sleep(0.2)  # the alone run, then the load's warm-up
    bench.send_signal(signal.SIGTERM)
    out, err = bench.communicate(timeout=60)
    assert bench.returncode == 130 and err.strip().splitlines()[-1] == "stopped: no result"
    assert "Traceback" not in err and "medians" not in out
    assert pids_gone(tmp_path), "the load outlived a SIGTERM to the bench"


def test_a_load_that_ends_before_the_loop_and_a_loop_that_never_trains_are_exit_1():
    done = run("--repeats", "1", "--warmup", "1", "--load", "true")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == (
        "error: beside: the load ended (exit 0) before the loop started: give a longer one or "
        "a shorter --warmup")
    # cpu_kernels is a setting like any other here (bench_limit refuses it for --onednn)
    idle = run("--repeats", "1", "--set", "learn_start=400", "cpu_kernels=eigen")
    assert idle.returncode == 1
    assert idle.stderr.strip().splitlines()[-1] == (
        "error: alone: no gradient step in 300 agent steps: give --steps above the loop's "
        "learn_start")


def test_bad_input_is_one_line_and_exit_2_before_anything_runs():
    for extra, message in ((["--preset", "nope"], "error: --preset: --config nope: unknown"),
                           (["--set", "batch_size=0"], "error: batch_size=0: must be"),
                           (["--env", "NOEQUALS"], "--env takes KEY=VALUE items"),
                           (["--env", "=x"], "--env takes KEY=VALUE items")):
        done = run(*extra)
        assert done.returncode == 2, extra
        assert message in done.stderr.strip().splitlines()[-1], done.stderr
        assert "Traceback" not in done.stderr and "alone 1" not in done.stdout
