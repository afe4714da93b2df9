"""bench/bench_beside.py: a real CartPole loop alone and beside a real load, the load stopped
after each run, and the refusals."""
import json
import os
import subprocess
import sys
import time

from tests.conftest import ROOT

BENCH = [sys.executable, str(ROOT / "bench" / "bench_beside.py"), "--preset", "cartpole",
         "--steps", "300", "--learn-start", "100"]


def run(*extra):
    return subprocess.run([*BENCH, *extra], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_loop_alone_and_beside_a_load_that_is_stopped_after(tmp_path):
    pids = tmp_path / "pids"
    # a load of two processes (a shell and its child), each writing its pid and spinning
    load = (f"{sys.executable} -c \"import os; open('{pids}', 'a').write(str(os.getpid()) + "
            f"'\\n'); exec('while True: pass')\" & echo $$ >> {pids}; wait")
    done = run("--repeats", "1", "--warmup", "1", "--load", load, "--json")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    (alone,), (beside,) = result["alone"], result["beside"]
    for row in (alone, beside):
        assert row["steps_per_s"] > 0 and 0 < row["loop_cores"] <= row["machine_cores"] + 0.05
    assert beside["machine_cores"] > 0.6 * min(2, os.cpu_count())  # the load ran beside it
    assert result["ratio"] == beside["steps_per_s"] / alone["steps_per_s"]
    assert "beside 1:" in done.stdout and "median: alone" in done.stdout
    started = [int(line) for line in pids.read_text().split()]
    assert len(started) == 2
    deadline = time.time() + 10
    while any(map(alive, started)) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(map(alive, started)), "the load's processes outlived the bench"


def test_a_load_that_ends_before_the_loop_is_one_line_and_exit_1():
    done = run("--repeats", "1", "--warmup", "1", "--load", "true")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == (
        "error: beside: the load ended (exit 0) before the loop started: give a longer one or "
        "a shorter --warmup")


def test_bad_input_is_one_line_and_exit_2_before_anything_runs():
    for extra, message in ((["--preset", "nope"], "error: --preset: --config nope: unknown"),
                           (["--set", "batch_size=0"], "error: batch_size=0: must be"),
                           (["--env", "NOEQUALS"], "--env takes KEY=VALUE items")):
        done = run(*extra)
        assert done.returncode == 2, extra
        assert message in done.stderr.strip().splitlines()[-1], done.stderr
        assert "alone 1" not in done.stdout
