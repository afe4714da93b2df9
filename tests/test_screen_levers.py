"""bench/screen_levers.py: every variant on every seed to its final test, a run resumed from
its checkpoint rather than started again, a folder without one moved aside, never deleted."""
import subprocess
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "bench"))
import screen_levers  # noqa: E402


def screen(out, *args):
    return subprocess.run(
        [sys.executable, str(ROOT / "bench" / "screen_levers.py"), "--config", "cartpole",
         "--steps", "300", "--checkpoint-every", "100", "--out", str(out),
         "--common", "final_eval_episodes=2 learn_start=50", *args],
        capture_output=True, text=True, timeout=600)


def test_each_seed_runs_to_its_test_and_a_second_call_resumes_only_what_is_not_done(tmp_path):
    done = screen(tmp_path, "--seeds", "0", "1", "--variant", "base=", "--last-games", "3")
    assert done.returncode == 0, done.stderr
    first = screen_levers.result(tmp_path / "base" / "seed_0.json")
    assert first["episodes"] == 2 and screen_levers.result(tmp_path / "base" / "seed_1.json")
    assert "base [the preset]: " in done.stdout
    assert "2 seeds (under 3 seeds: this decides nothing): mean" in done.stdout
    scores = [float(line.split(",")[3]) for line in
              (tmp_path / "base" / "seed_1" / "log.csv").read_text().splitlines()[1:]]
    training = next(line for line in done.stdout.splitlines() if "training" in line)
    assert training.startswith("  training, its last 3 games: ") and len(scores) > 3
    assert f"{sum(scores[-3:]) / 3:.1f} (seed 1); 2 seeds (under 3" in training
    (tmp_path / "base" / "seed_0.json").write_text(  # as if its test had been cut short
        '{"final_eval": {"mean": 1.0, "std": 0.0, "episodes": 1, "complete": false}}\n')
    (tmp_path / "lr" / "seed_0").mkdir(parents=True)  # a run killed before its checkpoint
    (tmp_path / "lr" / "seed_0" / "log.csv").write_text("episode\n")
    again = screen(tmp_path, "--seeds", "0", "--variant", "base=",
                   "--variant", "lr=learning_rate=0.002")
    assert again.returncode == 0, again.stderr
    runs = [line for line in again.stdout.splitlines() if "main.py" in line]
    assert len(runs) == 2 and "--load" in runs[0] and "--config cartpole" in runs[1]
    assert screen_levers.result(tmp_path / "base" / "seed_0.json")["mean"] == first["mean"]
    assert (tmp_path / "lr" / "seed_0.lost-1" / "log.csv").read_text() == "episode\n"
    assert "learning_rate=0.002" in runs[1] and screen_levers.result(
        tmp_path / "lr" / "seed_0.json")
    drawn = tmp_path / "seeds.png"
    report = screen(tmp_path, "--seeds", "0", "1", "--variant", "lr=learning_rate=0.002",
                    "--report", "--figure", str(drawn))
    assert "main.py" not in report.stdout and "not done: seed 1" in report.stdout
    assert report.stdout.splitlines()[-1] == str(drawn)
    assert drawn.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and drawn.stat().st_size > 5_000


@pytest.mark.parametrize("bad", ["base", "=x=1", "a/b=", "x=learning_rate"])
def test_a_variant_that_is_not_name_equals_settings_is_one_line(tmp_path, bad):
    done = screen(tmp_path, "--variant", bad)
    assert done.returncode == 2 and "NAME=SETTINGS" in done.stderr
    assert "Traceback" not in done.stderr and not any(tmp_path.iterdir())


@pytest.mark.parametrize("bad, says", [(["--last-games", "0"], "--last-games must be positive"),
                                       (["--figure", "no/such/f.png"], "there is no folder"),
                                       (["--scores", "no/such/s.json"], "there is no folder")])
def test_a_bad_report_option_is_one_line(tmp_path, bad, says):
    done = screen(tmp_path, "--variant", "base=", "--report", *bad)
    assert done.returncode == 2 and says in done.stderr
    assert "Traceback" not in done.stderr and not any(tmp_path.iterdir())


def test_a_sigterm_checkpoints_the_run_in_progress_and_the_next_call_resumes_it(tmp_path):
    import signal
    import time
    command = [sys.executable, str(ROOT / "bench" / "screen_levers.py"), "--config", "cartpole",
               "--steps", "4000", "--seeds", "0", "--variant", "base=", "--out", str(tmp_path),
               "--common", "final_eval_episodes=2 learn_start=50"]
    runner = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "base" / "seed_0" / "log.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 3):
        time.sleep(0.05)  # two episodes logged: the loop is running, start-up is over
    runner.send_signal(signal.SIGTERM)
    _, err = runner.communicate(timeout=120)
    assert runner.returncode == 130 and "run the same command again" in err
    assert (tmp_path / "base" / "seed_0" / "checkpoint.h5").exists()
    assert screen_levers.result(tmp_path / "base" / "seed_0.json") is None  # stopped: no result
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "--load" in again.stdout, again.stderr
    assert screen_levers.result(tmp_path / "base" / "seed_0.json")["episodes"] == 2


def test_a_run_without_a_final_test_and_a_changed_screening_are_refused(tmp_path):
    done = screen(tmp_path, "--seeds", "0", "--variant", "base=",
                  "--common", "final_eval_episodes=0 learn_start=50")
    assert done.returncode == 1 and "without a complete final test" in done.stderr
    changed = screen(tmp_path, "--seeds", "0", "--variant", "base=", "--steps", "400",
                     "--common", "final_eval_episodes=0 learn_start=50")
    assert changed.returncode == 2 and "give another --out" in changed.stderr
    assert len(changed.stderr.strip().splitlines()) == 1 and "main.py" not in changed.stdout


def test_the_score_file_keeps_a_done_run_whose_folder_is_gone_and_refuses_another_screening(
        tmp_path):
    import json
    import shutil
    scores = tmp_path / "scores.json"
    done = screen(tmp_path / "out", "--seeds", "0", "1", "--variant", "base=", "--last-games", "3",
                  "--scores", str(scores))
    assert done.returncode == 0, done.stderr
    kept = json.loads(scores.read_text())
    assert kept["screening"] == {"config": "cartpole", "steps": 300,
                                 "common": ["final_eval_episodes=2", "learn_start=50"]}
    assert [(run["variant"], run["seed"]) for run in kept["runs"]] == [("base", 0), ("base", 1)]
    test = screen_levers.result(tmp_path / "out" / "base" / "seed_1.json")
    assert kept["runs"][1]["test"] == {key: test[key] for key in ("mean", "std", "episodes")}
    assert kept["runs"][1]["cpu"] and kept["runs"][1]["last_games"] == 3
    training = next(line for line in done.stdout.splitlines() if "training" in line)
    kept["runs"][0]["cpu"] = "recorded elsewhere"  # seed 0: held, so never rewritten
    del kept["runs"][1]  # seed 1: done here and not held yet
    scores.write_text(json.dumps(kept))
    held = scores.read_bytes()
    looked = screen(tmp_path / "out", "--seeds", "0", "1", "--variant", "base=", "--report",
                    "--last-games", "3", "--scores", str(scores))
    assert looked.returncode == 0 and scores.read_bytes() == held  # --report writes nothing
    added = screen(tmp_path / "out", "--seeds", "0", "1", "--variant", "base=", "--last-games",
                   "3", "--scores", str(scores))
    assert added.returncode == 0 and "main.py" not in added.stdout
    kept = json.loads(scores.read_text())
    assert [run["cpu"] == "recorded elsewhere" for run in kept["runs"]] == [True, False]
    assert kept["runs"][1]["test"] == {key: test[key] for key in ("mean", "std", "episodes")}
    held = scores.read_bytes()
    shutil.rmtree(tmp_path / "out")  # the machine replaced: its run folders lost
    again = screen(tmp_path / "new", "--seeds", "0", "1", "--variant", "base=", "--report",
                   "--last-games", "3", "--scores", str(scores))
    assert again.returncode == 0, again.stderr
    assert f"{test['mean']:.1f} ± {test['std']:.1f} (seed 1, score file)" in again.stdout
    assert training in again.stdout.splitlines() and "not done" not in again.stdout
    rerun = screen(tmp_path / "new", "--seeds", "0", "1", "--variant", "base=", "--last-games",
                   "3", "--scores", str(scores))
    assert rerun.returncode == 0 and "main.py" not in rerun.stdout  # a seed it holds is done
    assert not (tmp_path / "new" / "base" / "seed_0").exists()
    (tmp_path / "scores.json.part").mkdir()  # the file cannot be written
    blocked = screen(tmp_path / "new", "--seeds", "2", "--variant", "base=", "--scores",
                     str(scores))
    assert blocked.returncode == 1 and "could not write it" in blocked.stderr
    assert "Traceback" not in blocked.stderr and scores.read_bytes() == held
    assert screen_levers.result(tmp_path / "new" / "base" / "seed_2.json")  # the run kept
    other = screen(tmp_path / "new", "--seeds", "0", "--variant", "base=", "--report",
                   "--last-games", "5", "--scores", str(scores))
    assert "training" not in other.stdout  # kept at 3 games: no figure at another count
    for args, says in ((["--steps", "400"], "holds the screening"),
                       (["--variant", "base=learning_rate=0.002"],
                        "its variant 'base' ran with []")):
        refused = screen(tmp_path / "new", "--scores", str(scores),  # the last --steps counts
                         *([] if "--variant" in args else ["--variant", "base="]), *args)
        assert refused.returncode == 2 and says in refused.stderr, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1 and "main.py" not in refused.stdout
    scores.write_text("{not json")
    broken = screen(tmp_path / "new", "--variant", "base=", "--scores", str(scores))
    assert broken.returncode == 2 and "not a score file" in broken.stderr
    assert scores.read_text() == "{not json"
    assert not (tmp_path / "new" / "base" / "seed_0").exists()  # refused before any run


@pytest.mark.parametrize("change, says", [
    (lambda runs: runs.append(dict(runs[0])), "is in it twice"),
    (lambda runs: runs[0]["test"].update(mean="2117.0"), "not a run"),
    (lambda runs: runs[0].update(seed=0.5), "not a run"),
    (lambda runs: runs[0].update(training="1.0"), "not a run")])
def test_a_score_file_that_does_not_hold_runs_is_one_line_and_left_as_it_is(tmp_path, change,
                                                                             says):
    import json
    run = {"variant": "base", "settings": [], "seed": 0, "last_games": 3, "training": 2.0,
           "test": {"mean": 1.0, "std": 0.0, "episodes": 2}, "cpu": "x", "source": "x"}
    kept = {"screening": {"config": "cartpole", "steps": 300,
                          "common": ["final_eval_episodes=2", "learn_start=50"]}, "runs": [run]}
    scores = tmp_path / "scores.json"
    scores.write_text(json.dumps(kept))
    good = screen(tmp_path / "out", "--seeds", "0", "--variant", "base=", "--report",
                  "--last-games", "3", "--scores", str(scores))
    assert "1.0 ± 0.0 (seed 0, score file)" in good.stdout and "2.0 (seed 0)" in good.stdout
    change(kept["runs"])
    scores.write_text(json.dumps(kept))
    bad = screen(tmp_path / "out", "--seeds", "0", "--variant", "base=", "--scores", str(scores))
    assert bad.returncode == 2 and "not a score file" in bad.stderr and says in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "main.py" not in bad.stdout
    assert scores.read_text() == json.dumps(kept)
