"""Stable-Baselines3 for the benches, in its own virtual environment (bench/.sb3-venv), never a
project dependency. Created on first use: torch 2.13.0 first (the CPU wheel on this machine's
disk), then SB3."""
import json
import subprocess
import sys
import time
from pathlib import Path

VENV = Path(__file__).resolve().parent / ".sb3-venv"


def ensure_sb3():
    python = VENV / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        pip = [str(python), "-m", "pip", "install", "-q"]
        subprocess.run(pip + ["torch==2.13.0"], check=True)
        subprocess.run(pip + ["stable-baselines3", "gymnasium[atari]", "opencv-python-headless"],
                       check=True)
    return python


def timed_process(command, cwd="/tmp"):
    """Run `command`; (its last stdout line as JSON, the process's whole wall time: start-up,
    imports and exit included, what a user waits for). `cwd` keeps the project off the path."""
    start = time.perf_counter()
    out = subprocess.run(command, capture_output=True, text=True, cwd=cwd)
    whole = time.perf_counter() - start
    if out.returncode:
        sys.exit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1]), whole
