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
