"""Nothing lost: a run killed (SIGKILL) at random moments, checkpoint writes included, always
leaves a newest checkpoint that loads and resumes. The bench (`bench/bench_kill.py`) runs 20
such trials; CI runs a few."""
import contextlib
import os
import random
import shutil
import re
import signal
import subprocess
import sys
import time

import pytest

from keras_dqn import checkpoint
from tests.conftest import ROOT, Running, run_here, run_main

TRAIN = ["--config", "cartpole", "--seed", "0", "--steps", "100000", "--set", "tensorboard=0",
         "checkpoint_every=150", "plot_every=5"]


def kill_trials(run_dir, trials, seed=0):
    """Start (or resume) a run, SIGKILL it after a random delay, check the newest checkpoint
    loads and holds at least the previous one's steps, and that a resume finds its replay;
    returns how many checks were made."""
    rng = random.Random(seed)
    checked, last_step = 0, 0
    for _ in range(trials):
        checkpoint = run_dir / "checkpoint.h5"
        if not checkpoint.exists():  # killed before its first checkpoint: start the run anew
            for path in run_dir.iterdir():
                path.unlink()
        resume = ["--load", str(checkpoint)] if checkpoint.exists() else ["--run-dir", str(run_dir)]
        args = TRAIN[2:] if resume[0] == "--load" else TRAIN
        process = subprocess.Popen([sys.executable, str(ROOT / "main.py"), *resume, *args],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        started = ""
        for line in process.stdout:  # past TensorFlow's start-up: the loop is running
            started += line
            if line.startswith("Eps: "):
                break
        if resume[0] == "--load":
            assert "replay memory restored" in started, started
        time.sleep(rng.uniform(0.0, 3.0))
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
        if checkpoint.exists():
            tested = run_here("--load", checkpoint, "--evaluate", "1", "--json")
            assert tested.returncode == 0, tested.stderr[-2000:]
            step = int(re.search(r"step ([\d,]+)", tested.stdout).group(1).replace(",", ""))
            assert step >= last_step  # a kill never loses a checkpoint already written
            checked, last_step = checked + 1, step
    return checked


def test_sigkill_at_random_moments_leaves_a_loadable_checkpoint(tmp_path):
    assert kill_trials(tmp_path, trials=3) >= 2
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "50", "--json")
    assert resumed.returncode == 0, resumed.stderr[-2000:]


def test_ctrl_c_during_an_evaluation_checkpoints_and_exits_0(tmp_path):
    # an evaluation that would never end (1e9 frames) starts at step 600
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "main.py"), "--config", "cartpole", "--seed", "0",
         "--run-dir", str(tmp_path), "--set", "tensorboard=0", "eval_every=600",
         "eval_episodes=none", "eval_frames=1000000000", "learn_start=50000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in process.stdout:
        if line.startswith("Evaluating at step"):
            break
    time.sleep(1)  # inside the evaluation
    started = time.time()
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, err[-2000:]
    assert time.time() - started < 15
    assert "SIGINT: saving a checkpoint" in out and "Evaluation at step" not in out
    assert (tmp_path / "checkpoint.h5").exists()


# main.py with the plot that episode 20 starts sending SIGTERM to its own process, then
# drawing; each plot call leaves "start N" / "end N" in plots.txt
PLOT_THEN_SIGTERM = r"""
import os, signal, sys
sys.path.insert(0, sys.argv[1])
import main
from keras_dqn import plotting
drawn, calls = plotting.plot_run, []

def plot_run(run_dir):
    calls.append(len(calls) + 1)
    with open(os.path.join(run_dir, "plots.txt"), "a") as log:
        log.write(f"start {calls[-1]}\n")
    if calls[-1] == 1:
        os.kill(os.getpid(), signal.SIGTERM)  # the signal lands while this plot is drawn
    paths = drawn(run_dir)
    with open(os.path.join(run_dir, "plots.txt"), "a") as log:
        log.write(f"end {calls[-1]}\n")
    return paths

plotting.plot_run = plot_run
sys.exit(main.main(sys.argv[2:]))
"""


def test_sigterm_during_a_plot_finishes_it_then_checkpoints_and_exits_0(tmp_path):
    process = subprocess.run(
        [sys.executable, "-c", PLOT_THEN_SIGTERM, str(ROOT), "--config", "cartpole", "--seed",
         "0", "--run-dir", str(tmp_path), "--set", "tensorboard=0", "plot_every=20"],
        capture_output=True, text=True, timeout=120)
    assert process.returncode == 0, process.stderr[-2000:]
    assert "SIGTERM: saving a checkpoint" in process.stdout
    # the plot in progress ran to its end before the loop stopped (the end-of-run plot follows)
    assert (tmp_path / "plots.txt").read_text().splitlines()[:2] == ["start 1", "end 1"]
    meta, _ = checkpoint.inspect(tmp_path / "checkpoint.h5")
    assert meta["episode"] == 20  # stopped after the episode whose plot was interrupted


def test_a_non_finite_loss_stops_with_exit_1_and_keeps_the_checkpoint(tmp_path):
    trained = run_here("--config", "cartpole", "--seed", "0", "--steps", "300", "--run-dir",
                       tmp_path, "--set", "tensorboard=0", "learn_start=100")
    assert trained.returncode == 0, trained.stderr[-2000:]
    saved = (tmp_path / "checkpoint.h5").read_bytes()
    exploded = run_main("--load", tmp_path / "checkpoint.h5", "--steps", "300",  # whole stderr
                        "--set", "learning_rate=1e30")
    assert exploded.returncode == 1
    message = exploded.stderr.strip().splitlines()
    assert len(message) == 1 and "non-finite loss" in message[0] and "at step" in message[0]
    assert (tmp_path / "checkpoint.h5").read_bytes() == saved


# main.py with Ctrl-C pressed (SIGINT to its own process) when the plot command starts reading
# the log, or when main.py imports its first module: wherever it lands, one line and exit 130
INTERRUPTED_AT = r"""
import os, runpy, signal, sys
root, where = sys.argv[1], sys.argv[2]
sys.path.insert(0, root)
sys.argv = [os.path.join(root, "main.py")] + sys.argv[3:]

class InterruptAtImport:
    def find_spec(self, name, path=None, target=None):
        if name == "keras_dqn.cli":
            os.kill(os.getpid(), signal.SIGINT)
        return None

if where == "import":
    sys.meta_path.insert(0, InterruptAtImport())
else:
    from keras_dqn import plotting
    reading = plotting.read_log
    def read_log(path):
        os.kill(os.getpid(), signal.SIGINT)
        return reading(path)
    plotting.read_log = read_log
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def test_ctrl_c_during_the_plot_command_is_one_line_and_exit_130(tmp_path):
    from keras_dqn import run_folder
    rows = "".join(f"{i},{10 * i},10,{i % 50},0.5,0.1,{i},20.0,{i}\n" for i in range(1, 1001))
    (tmp_path / "log.csv").write_text(",".join(run_folder.LOG_FIELDS) + "\n" + rows)
    for where, line in [("plot", "plot stopped (interrupted)"),
                        ("import", "stopped during start-up (interrupted); nothing was written")]:
        process = subprocess.run([sys.executable, "-c", INTERRUPTED_AT, str(ROOT), where, "plot",
                                  str(tmp_path)], capture_output=True, text=True, timeout=120)
        assert process.returncode == 130, (where, process.stderr[-2000:])
        assert process.stderr.strip().splitlines() == [line], where
        assert not list(tmp_path.glob("*.png")), where  # stopped before drawing anything


def test_one_writer_per_run_folder_and_kill_9_frees_it(tmp_path):
    """While a run trains in a folder, a fresh start there and a resume of it are refused with
    one line naming the folder and the trainer's pid, before they read or write anything; a
    kill -9 of the trainer frees the folder (the OS drops its lock) for the next resume."""
    first = run_here("--config", "cartpole", "--seed", "0", "--steps", "300", "--run-dir",
                     tmp_path, "--set", "tensorboard=0")
    assert first.returncode == 0, first.stderr[-2000:]
    trainer = Running("--load", tmp_path / "checkpoint.h5", "--steps", "1000000", "--set",
                      "plot_every=0", "checkpoint_every=200")
    trainer.wait_for("Eps: ")
    assert (tmp_path / "writer.pid").read_text().split() == [str(trainer.process.pid)]
    for args in (["--config", "cartpole", "--run-dir", tmp_path, "--steps", "10"],
                 ["--load", tmp_path / "checkpoint.h5", "--steps", "10"]):
        before = sorted(p.name for p in tmp_path.iterdir())
        refused = run_here(*args)
        assert refused.returncode == 2, refused.stderr[-2000:]
        assert refused.stderr.strip().splitlines() == [
            f"error: {tmp_path} is being written by another process (pid "
            f"{trainer.process.pid}); wait for it to end, or choose another --run-dir"]
        assert refused.stdout == ""  # refused before it read or printed anything
        assert (tmp_path / "writer.pid").read_text().split() == [str(trainer.process.pid)]
        assert set(before) <= {p.name for p in tmp_path.iterdir()}  # nothing of it removed
    trainer.send(signal.SIGKILL)
    trainer.finish()
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "50", "--json")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert not (tmp_path / "writer.pid").exists()  # the resume's own, removed as it ended


@contextlib.contextmanager
def tmpfs(where, size):
    """A real file system of `size` (tmpfs) at `where`; the test is skipped where this process
    may not mount one (mounting needs root)."""
    where.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                                  str(where)], capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        pytest.skip("no mount command here: the full-disk test needs a small tmpfs")
    if mounted.returncode:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.strip()}): the "
                    f"full-disk test needs root")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], capture_output=True, timeout=30)


@pytest.fixture
def small_disk(tmp_path):
    """64 KiB, where a CartPole run's log fits and its checkpoint does not."""
    with tmpfs(tmp_path / "disk", "64k") as where:
        yield where


def fill(disk, leave=0):
    """Fill `disk` but for `leave` bytes."""
    stats = os.statvfs(disk)
    with open(disk / "filler", "wb") as filler:
        filler.write(b"\0" * (stats.f_bavail * stats.f_frsize - leave))


def test_a_full_disk_is_a_non_zero_exit_with_one_line_saying_what_is_left(small_disk):
    """Every save refused by a full disk: each says so, and the run ends with exit 1 and a line
    saying that no checkpoint of it exists (where it once ended "checkpoint: None", exit 0). A
    fresh start on a disk already full is one line and exit 2, and leaves no folder."""
    run_dir = small_disk / "run"
    full = run_here("--config", "cartpole", "--seed", "0", "--steps", "300", "--run-dir",
                    run_dir, "--set", "tensorboard=0", "checkpoint_every=100", "plot_every=0")
    assert full.returncode == 1, full.stdout[-1000:] + full.stderr[-2000:]
    lines = full.stderr.strip().splitlines()
    assert "Traceback" not in full.stderr
    assert lines[0] == ("checkpoint.h5 not written (No space left on device); there is no "
                        "earlier one")
    assert lines[-1] == ("error: the final checkpoint (step 300) was not written; no checkpoint "
                         "of this run exists: free some space, or choose another --run-dir")
    assert not (run_dir / "checkpoint.h5").exists() and "checkpoint: None" not in full.stdout
    with open(small_disk / "filler", "wb", buffering=0) as filler:  # the rest of the disk
        with pytest.raises(OSError):
            while True:
                filler.write(b"\0" * 4096)
    started = run_here("--config", "cartpole", "--steps", "10", "--run-dir", small_disk / "new")
    assert started.returncode == 2, started.stderr[-2000:]
    assert started.stderr.strip().splitlines() == [
        f"error: run folder {small_disk / 'new'} is not writable (No space left on device); "
        f"choose another with --run-dir"]
    assert not (small_disk / "new").exists()


def test_a_refused_writer_leaves_the_holders_folder_alone(tmp_path):
    """In one process as in two (each holder its own descriptor, and flock locks a descriptor's
    open file): the second asker is refused, naming the first, and neither its refusal nor
    the end of a start that wrote nothing leaves a trace: the folder the holder made goes
    with it, empty."""
    from keras_dqn.errors import UserError
    from keras_dqn.run_folder import sole_writer
    folder = tmp_path / "a" / "run"
    with sole_writer(folder):
        with pytest.raises(UserError, match=rf"pid {os.getpid()}\); wait for it to end"):
            with sole_writer(folder):
                pass
        assert sorted(p.name for p in folder.iterdir()) == ["writer.pid"]
    assert not folder.exists() and (tmp_path / "a").exists()


def test_a_resume_onto_a_full_disk_is_one_line_and_leaves_the_log_as_it_was(tmp_path):
    """The resume's lock file takes the disk's last page and the log's rewrite (a torn last
    row to drop) finds none: one line, exit 2, every file as it was."""
    made = tmp_path / "made"
    assert run_here("--config", "cartpole", "--seed", "0", "--steps", "300", "--run-dir", made,
                    "--set", "tensorboard=0").returncode == 0
    with tmpfs(tmp_path / "disk", "4m") as disk:
        run = disk / "run"
        shutil.copytree(made, run)
        with open(run / "log.csv", "a") as log:
            log.write("99,12")  # a row a kill cut off: resuming rewrites the log without it
        before = {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()}
        fill(disk, leave=os.statvfs(disk).f_frsize)
        out = run_here("--load", run / "checkpoint.h5", "--steps", "50")
        assert out.returncode == 2, out.stdout[-1000:] + out.stderr[-2000:]
        assert out.stderr.strip().splitlines() == [
            f"error: {run / 'log.csv'} cannot be written (No space left on device); it is as "
            f"it was: free some space, or resume into another --run-dir"]
        assert {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()} == before


# main.py whose start-up, once the run folder is held, says so and then waits in the agent's
# building, where a SIGTERM finds it
SLOW_START = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import main
from keras_dqn import building
build = building.prepared_agent

def prepared_agent(*args, **kwargs):
    print("building the agent", flush=True)
    time.sleep(60)
    return build(*args, **kwargs)

building.prepared_agent = prepared_agent
sys.exit(main.main(sys.argv[2:]))
"""


@pytest.mark.parametrize("fresh", [True, False], ids=["fresh", "resumed"])
def test_sigterm_during_start_up_is_one_line_and_leaves_nothing(tmp_path, fresh):
    """SIGTERM before the loop (which then takes SIGTERM as a request to checkpoint and
    stop): exit 143, one line, and the fresh run's folder gone, a resumed one's unchanged."""
    run = tmp_path / "run"
    if not fresh:
        assert run_here("--config", "cartpole", "--steps", "200", "--run-dir", run,
                        "--set", "tensorboard=0").returncode == 0
    before = {p.name: p.read_bytes() for p in run.iterdir()} if not fresh else None
    args = (["--config", "cartpole", "--run-dir", run] if fresh
            else ["--load", run / "checkpoint.h5"])
    process = Running(ROOT, *args, "--steps", "100", code=SLOW_START)
    process.wait_for("building the agent")
    process.send(signal.SIGTERM)
    code, out, err = process.finish()
    assert code == 143, err[-2000:]
    assert err.strip().splitlines() == ["stopped during start-up (SIGTERM); nothing was written"]
    if fresh:
        assert not run.exists()
    else:
        assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_a_lock_file_its_holder_removed_meanwhile_is_not_the_lock(tmp_path, monkeypatch):
    """The lock is an flock on RUN/writer.pid, which a holder removes as it ends: a process
    that opened the old file just before then locks the file that is there now, so two
    processes never both believe they hold the folder."""
    import fcntl

    from keras_dqn.run_folder import WRITER, sole_writer
    (tmp_path / WRITER).write_text("1\n")  # the holder's, about to end
    locking, locked = fcntl.flock, []

    def flock(handle, operation):
        locked.append(os.fstat(handle).st_ino)
        if len(locked) == 1:
            (tmp_path / WRITER).unlink()  # the holder ends between this open and its lock
        return locking(handle, operation)
    monkeypatch.setattr(fcntl, "flock", flock)
    with sole_writer(tmp_path):
        assert len(locked) == 2  # the removed file was let go, the new one locked
        assert os.stat(tmp_path / WRITER).st_ino == locked[1]
        assert (tmp_path / WRITER).read_text() == f"{os.getpid()}\n"
    assert not (tmp_path / WRITER).exists()


def test_an_in_process_call_gives_back_the_callers_sigterm_handler():
    """main() catches SIGTERM for its start-up only: a notebook or a test calling it keeps
    its own handler afterwards."""
    import main
    from keras_dqn import cli

    def mine(signum, frame):
        pass
    before = signal.signal(signal.SIGTERM, mine)
    try:
        assert main.main(["--config", "cartpole", "--show"]) == 0
        assert signal.getsignal(signal.SIGTERM) is mine
        assert cli.main(["plot"]) == 2  # a refusal gives it back too
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, before)
