import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
MAX_WORKERS = 8  # each worker imports TensorFlow (about 0.7 GB)
# The Ctrl-C tests send SIGINT to main.py in a child process. A job started in the background
# by a shell without job control (`nohup ./.ci/run &`) has SIGINT ignored, its children
# inherit that and Python then sets no KeyboardInterrupt handler, so a SIGINT that lands
# before main.py sets its own is dropped. With Python's handler here, children start with
# the default again.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
HANG_LOG = ROOT / ".pytest_cache" / f"run_here-hang-{os.getpid()}.txt"  # see run_here


def pytest_xdist_auto_num_workers(config):
    """`-n auto` (setup.cfg): one worker per core this process may use (its affinity, and a
    cgroup CPU quota where one is set), at most MAX_WORKERS, where xdist would count physical
    cores (one on many 2-vCPU machines) when psutil is installed. PYTEST_XDIST_AUTO_NUM_WORKERS,
    PYTHON_CPU_COUNT and `-X cpu_count` still decide where set; `-n 0` runs serially."""
    if ({"PYTEST_XDIST_AUTO_NUM_WORKERS", "PYTHON_CPU_COUNT"} & set(os.environ)
            or "cpu_count" in sys._xoptions):
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
        else os.cpu_count() or 1
    try:  # cgroup v2: "max 100000", or "200000 100000" for two CPUs' worth
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()
        cores = min(cores, max(1, int(quota) // int(period)))
    except (OSError, ValueError):
        pass
    return min(cores, MAX_WORKERS)


def run_main(*args, cwd=None, timeout=120):
    """Run `python main.py ARGS` in a fresh process; returns the CompletedProcess."""
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout)


ENTRIES = {"main": "main", "car_racing": "car_racing.__main__"}


def run_here(*args, cwd=None, module="main", timeout=300):
    """`python main.py ARGS` (module="car_racing": `python -m car_racing ARGS`; or a script's
    module whose main(argv) is its command line, e.g. "bench.car_racing_laps") run inside
    this process, returned as `run_main` returns it, so that a command does not pay a fresh
    interpreter's start-up (about 15 s here with TensorFlow's import; a short training run
    in-process takes a tenth of that). Never for deterministic=1: TensorFlow's op determinism
    cannot be turned off again. Warnings and log records land in its stderr as a fresh process
    would print them (what TensorFlow's C++ code, env workers and ffmpeg write goes to the real
    stderr, so a check that stderr holds one line, or no TensorFlow log, needs a fresh
    process); the signal handlers and the Keras dtype policy it changes are put back. A run
    past `timeout` writes every thread's traceback to HANG_LOG and ends its test process, and
    with it the run (setup.cfg's --max-worker-restart=0; with `-n 0` the session ends).
    Tests of signals, kills, imports and start-up keep fresh processes."""
    import contextlib
    import faulthandler
    import importlib
    import io
    import logging
    import warnings
    entry = importlib.import_module(ENTRIES.get(module, module))
    argv = list(map(str, args))
    out, err = io.StringIO(), io.StringIO()
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    policy = sys.modules["keras"].mixed_precision.global_policy().name \
        if "keras" in sys.modules else "float32"
    log = logging.StreamHandler(err)
    log.setLevel(logging.WARNING)
    logging.getLogger().addHandler(log)
    here = os.getcwd()
    os.chdir(cwd or ROOT)  # contextlib.chdir is Python 3.11's; 3.10 is supported
    HANG_LOG.parent.mkdir(exist_ok=True)
    hang_log = open(HANG_LOG, "w")  # not stderr: pytest's capture of it dies with the process
    faulthandler.dump_traceback_later(timeout, exit=True, file=hang_log)  # a hang: a timeout
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings(record=True) as caught:
            warnings.resetwarnings()  # a fresh interpreter's filters, not pytest's
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                             ResourceWarning):
                warnings.simplefilter("ignore", category)
            try:
                code = entry.main(argv)
            except SystemExit as leaving:  # what the fresh process would exit with
                code = leaving.code
        for warning in caught:
            err.write(warnings.formatwarning(warning.message, warning.category,
                                             warning.filename, warning.lineno))
        if code is None:
            code = 0
        elif not isinstance(code, int):  # sys.exit("text"): printed, exit 1
            err.write(f"{code}\n")
            code = 1
    finally:
        faulthandler.cancel_dump_traceback_later()
        hang_log.close()
        os.unlink(HANG_LOG)  # reached only when it did not hang
        os.chdir(here)
        logging.getLogger().removeHandler(log)
        for sig, handler in handlers.items():
            if handler is not None:
                signal.signal(sig, handler)
        if "keras" in sys.modules:
            sys.modules["keras"].mixed_precision.set_global_policy(policy)
    if "tensorflow" in sys.modules:  # op determinism cannot be turned off again
        from tensorflow.python.framework import config as tf_config
        assert not tf_config.is_op_determinism_enabled(), \
            f"op determinism is on after run_here{tuple(argv)}: deterministic=1 needs run_main"
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


@pytest.fixture
def tiny_config():
    from keras_dqn.presets import preset
    return preset("cartpole").replace(hidden_units=(8,), memory_size=64, batch_size=8,
                                      learn_start=8, seed=0)


def training_parts(config, run_dir, plugin=None):
    """A real agent, real env envs and a run folder for driving `training.train` directly,
    built from `report`'s pieces (the core's by default)."""
    from keras_dqn import building
    from keras_dqn.vector_env import VectorEnv
    from keras_dqn.plugin import CORE
    from keras_dqn.run_folder import Run
    plugin = plugin or CORE
    run_dir.mkdir(parents=True, exist_ok=True)
    envs = VectorEnv(config, plugin.make_env)
    agent = building.build_agent(plugin, config, envs.pipeline, int(envs.action_space.n),
                                 envs.observation_space)
    return agent, envs, Run(run_dir, tensorboard=config.tensorboard)


def make_agent(config):
    """A real Agent on 4-float states and 2 actions, with the thesis's keyword arguments."""
    import numpy as np

    from keras_dqn.agent import Agent
    return Agent(2, learning_rate=config.learning_rate, input_dimension=(4,),
                 batch_size=config.batch_size, discount_factor=config.discount_factor,
                 memory_size=config.memory_size, epsilon=config.epsilon,
                 epsilon_decay=config.epsilon_decay, config=config, frame_dtype=np.float32)


def filled_agent(config, count=20):
    """An Agent on 4-float states and 2 actions (memory 64, batch 4) holding `count` random
    transitions, reward 1, none terminal."""
    import numpy as np

    from keras_dqn.agent import Agent
    agent = Agent(2, input_dimension=(4,), memory_size=64, batch_size=4, config=config,
                  frame_dtype=np.float32)
    rng = np.random.default_rng(0)
    for i in range(count):
        agent.store_transition(rng.standard_normal(4).astype(np.float32), i % 2, 1.0,
                               rng.standard_normal(4).astype(np.float32), False)
    return agent


def trained_agent(config, steps=40):
    """`make_agent`'s agent after `steps` stored transitions, learning as they come."""
    import numpy as np
    agent = make_agent(config)
    rng = np.random.default_rng(0)
    state = rng.standard_normal(4).astype(np.float32)
    for i in range(steps):
        nxt = rng.standard_normal(4).astype(np.float32)
        agent.store_transition(state, i % 2, 1.0, nxt, i % 10 == 9)
        agent.count_step()
        if agent.gradient_steps_due():
            agent.learn()
        state = nxt
    return agent


@contextlib.contextmanager
def started(args, log):
    """`python main.py ARGS` started beside the test, its stderr written to `log`; killed on
    the way out if it is still running (a failed test leaves nothing behind)."""
    with open(log, "w") as err:
        process = subprocess.Popen([sys.executable, str(ROOT / "main.py"), *map(str, args)],
                                   stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
        try:
            yield process
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


class Running:
    """`python main.py ARGS` (or `python -c CODE ARGS`) in a fresh process, its output read by
    threads, so a test can wait for a line with a deadline, signal, and collect the rest."""

    def __init__(self, *args, code=None):
        import queue
        import threading
        command = [sys.executable, "-c", code] if code else [sys.executable, str(ROOT / "main.py")]
        self.process = subprocess.Popen([*command, *map(str, args)], stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self.out, self.err, self.lines = [], [], queue.Queue()
        self.readers = [threading.Thread(target=self._read, args=(stream, into), daemon=True)
                        for stream, into in ((self.process.stdout, self.out),
                                             (self.process.stderr, self.err))]
        for reader in self.readers:
            reader.start()

    def _read(self, stream, into):
        for line in stream:
            into.append(line)
            if into is self.out:
                self.lines.put(line)
        if into is self.out:
            self.lines.put(None)  # end of output

    def wait_for(self, *prefixes, timeout=120):
        """The first stdout line starting with one of `prefixes`; fails at the deadline or at
        the end of the output."""
        import queue
        import time
        deadline = time.time() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(deadline - time.time(), 0.01))
            except queue.Empty:
                self.process.kill()
                pytest.fail(f"no line starting with {prefixes} within {timeout} s")
            if line is None:
                pytest.fail(f"output ended without a line starting with {prefixes}: "
                            f"{''.join(self.err)[-1500:]}")
            if line.startswith(prefixes):
                return line

    def send(self, signal_number):
        self.process.send_signal(signal_number)

    def finish(self, timeout=60):
        """(exit code, all stdout, all stderr) once the process has ended (killed, and the
        test failed, if it does not end within `timeout`)."""
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            pytest.fail(f"the process did not end within {timeout} s")
        for reader in self.readers:
            reader.join(timeout=10)
        return self.process.returncode, "".join(self.out), "".join(self.err)
