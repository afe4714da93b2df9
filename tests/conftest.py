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
