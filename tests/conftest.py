import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")


def run_main(*args, cwd=None, timeout=120):
    """Run `python main.py ARGS` in a fresh process; returns the CompletedProcess."""
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout)


@pytest.fixture
def tiny_config():
    from config import preset
    return preset("cartpole").replace(hidden_units=(8,), memory_size=64, batch_size=8,
                                      learn_start=8, seed=0)


def training_parts(config, run_dir):
    """A real agent, real env lanes and a run folder for driving `training.train` directly."""
    import lanes as lanes_module
    import main
    import training
    main.load_plugins()
    run_dir.mkdir(parents=True, exist_ok=True)
    lanes = lanes_module.Lanes(config)
    agent = main.build_agent(config, lanes.pipeline, int(lanes.action_space.n),
                             lanes.observation_space)
    return agent, lanes, training.Run(run_dir)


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
