"""Issue 5's figures in one run: the kill trials, resume equals uninterrupted, flat memory and
speed, and the step cost early and late (each script's own output, then their last lines).

    python bench/bench_reliability.py            # ~20 minutes on 2 cores
"""
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCRIPTS = [("bench_kill.py", "--trials", "20"), ("bench_resume.py", "--trials", "5"),
           ("bench_memory.py", "--steps", "20000", "--repeats", "3"),
           ("bench_step_cost.py", "--early", "2000", "--late", "20000")]


def main():
    started, summary = time.time(), []
    for script, *args in SCRIPTS:
        print(f"$ python bench/{script} {' '.join(args)}", flush=True)
        done = subprocess.run([sys.executable, str(HERE / script), *args], capture_output=True,
                              text=True)
        print(done.stdout + done.stderr, flush=True)
        lines = done.stdout.strip().splitlines() or [f"{script}: exit {done.returncode}"]
        summary.append(lines[-1] if done.returncode == 0 else f"{script}: FAILED "
                       f"(exit {done.returncode}): {(done.stderr.strip().splitlines() or [''])[-1]}")
    print("summary:")
    for line in summary:
        print(f"  {line}")
    print(f"({time.time() - started:.0f} s)")


if __name__ == "__main__":
    main()
