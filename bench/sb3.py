"""Stable-Baselines3 for the benches, in its own virtual environment (bench/.sb3-venv), never a
project dependency. Created on first use: torch 2.13.0 first (the CPU wheel on this machine's
disk), then SB3."""
import json
import subprocess
import sys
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


def run_sb3(python, code, *args):
    """Run `code` in the SB3 venv; its last stdout line is a JSON object."""
    out = subprocess.run([str(python), "-c", code, *map(str, args)], capture_output=True,
                         text=True, cwd="/tmp")
    if out.returncode:
        sys.exit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])
