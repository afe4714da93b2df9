"""bench/seeds_summary.py: the interquartile mean as rliable computes it, and no stopped run
counted as a result."""
import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "bench"))
import seeds_summary  # noqa: E402


def test_the_iqm_is_the_mean_of_the_middle_half():
    assert seeds_summary.iqm(np.array([8.0, 1, 7, 2, 6, 3, 5, 4])) == pytest.approx(4.5)
    assert seeds_summary.iqm(np.array([-121.7, -97.8, -100.0, -101.0])) == pytest.approx(-100.5)


def run_json(path, mean, complete=True):
    test = {"mean": mean, "std": 1.0, "episodes": 100, "complete": complete}
    path.write_text("resumed ...\n" + json.dumps({"steps": 10, "final_eval": test}) + "\n")
    return str(path)


def test_it_reports_each_seed_and_counts_the_solved(tmp_path):
    files = [run_json(tmp_path / f"seed{i}.json", mean) for i, mean in
             enumerate([-100.0, -105.0, -120.0])]
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "seeds_summary.py"), *files,
                          "--threshold", "-110"], capture_output=True, text=True, check=True).stdout
    assert "seed2: -120.0 ± 1.0 over 100 episodes  not solved" in out
    assert "3 seeds: mean -108.3, median -105.0" in out
    assert "solved on 2 of 3 seeds" in out


def test_a_run_whose_test_was_cut_short_is_refused(tmp_path):
    stopped = run_json(tmp_path / "seed0.json", -90.0, complete=False)
    with pytest.raises(SystemExit, match="no complete final test"):
        seeds_summary.final_test(stopped)


@pytest.mark.parametrize("content", [None, "", "not json\n", "[1, 2]\n"])
def test_a_file_that_is_not_a_runs_output_is_one_line(tmp_path, content):
    path = tmp_path / "seed0.json"
    if content is not None:
        path.write_text(content)
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "seeds_summary.py"), str(path)],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
