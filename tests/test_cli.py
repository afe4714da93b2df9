"""The command line, run as a user runs it: real envs, real files. Most commands run inside
this process (`run_here`); fresh processes where the process is what is tested (signals,
start-up, a stderr free of TensorFlow's log, a refusal from each stage)."""
import csv
import json
import time

import pytest

from tests.conftest import Running, run_here, run_main


def assert_user_error(result, *fragments):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


@pytest.mark.parametrize("args, fragment", [
    (["--env", "MsPacman-v9"], "unknown environment id"),
    (["--env", ""], "no environment id"),
    (["--env", "Pendulum-v1", "--config", "cartpole"], "discrete actions"),
    (["--env", "Blackjack-v1", "--config", "cartpole"], "observations of a Tuple space"),
    (["--config", "nope"], "unknown preset"),
    (["--set", "learning_rate=0"], "must be greater than 0"),
    (["--set", "batch_size=-4"], "must be greater than 0"),
    (["--set", "discount_factor=1.5"], "must be at most 1"),
    (["--set", "warp=9"], "unknown setting"),
    (["--set", "batch_size=abc"], "expected int"),
    (["--steps", "-1"], "must not be negative"),
    (["--evaluate", "3"], "needs --load"),
    (["--load", "no/such/checkpoint.h5"], "no such checkpoint"),
    (["--config", "cartpole", "--set", "memory_size=100000000000"], "is free"),
    # non-finite floats (nan would pin epsilon at its floor, inf blow up the optimizer)
    (["--set", "epsilon_decay=nan"], "must be a finite number"),
    (["--set", "learning_rate=inf"], "must be a finite number"),
    (["--set", "grad_clip_norm=nan"], "must be a finite number"),
    (["--set", "l2_regularization=nan"], "must be a finite number"),
    (["--config", "car_racing", "--set", "reward_increment=nan"], "must be a finite number"),
    (["--config", "car_racing", "--set", "gas_weight=nan"], "must be a finite number"),
    # settings that make the network unbuildable or learning impossible, refused up front
    (["--set", "frame_size=7", "--steps", "10"], "at least 36x36"),
    (["--set", "network=car_cnn"], "choose one of thesis_cnn, mlp"),  # the car report's
    (["--set", "gradient_steps=-1"], "must be greater than 0, or none"),  # version 0.1's -1
    (["--config", "car_racing", "--set", "frame_size=84", "--steps", "10"], "leave frame_size"),
    (["--set", "memory_size=8", "num_envs=2", "--steps", "10"], "not more than frame_stack=4"),
    (["--set", "learn_start=5000", "--steps", "10"], "learning would never start"),
    (["--set", "memory_size=1000", "n_step=100000"], "keep n_step at most 500"),  # 1 step/s once
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, fragment):
    assert_user_error(run_here(*args, cwd=tmp_path), fragment)  # no --run-dir: checkpoints/...
    assert list(tmp_path.glob("checkpoints/*")) == []  # no run folder left behind
    assert {p.name for p in tmp_path.iterdir()} <= {"checkpoints"}  # nor --load's, made


@pytest.mark.parametrize("args, fragment", [
    (["--set", "warp=9"], "unknown setting"),  # refused before TensorFlow is imported
    (["--config", "cartpole", "--set", "augment=shift", "--steps", "10"],  # by the network,
     "error: augment=shift moves image frames"),  # in its own words
])
def test_a_refusal_from_a_fresh_process_is_one_line_and_exit_2(tmp_path, args, fragment):
    assert_user_error(run_main(*args, "--run-dir", tmp_path / "run"), fragment)
    assert not (tmp_path / "run").exists()


def test_unwritable_run_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_user_error(run_here("--config", "cartpole", "--run-dir", blocker / "run"),
                      "not writable")


def test_bad_checkpoint_files_change_nothing(tmp_path):
    text = tmp_path / "checkpoint.h5"
    text.write_text("not hdf5")
    assert_user_error(run_here("--load", text, "--steps", "10"), "not a readable HDF5")
    assert text.read_text() == "not hdf5"


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("cartpole")
    result = run_main("--config", "cartpole", "--steps", "1500", "--seed", "0",
                      "--run-dir", run_dir, "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    return run_dir, result


def test_cartpole_smoke_writes_checkpoint_log_and_plots(cartpole_run):
    run_dir, result = cartpole_run
    for name in ("checkpoint.h5", "checkpoint.replay.npz", "log.csv", "train_plot.png",
                 "average_plot.png"):
        assert (run_dir / name).exists(), name
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 1500
    assert 0 < summary["loop_seconds"] < 60  # the loop alone, timed for the benches
    assert summary["replay_bytes_per_transition"] == pytest.approx(4 * 4 + 4 + 4 + 3)
    with open(run_dir / "log.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert int(rows[-1]["episode"]) == summary["episodes"] == len(rows)
    assert "Traceback" not in result.stderr and "oneDNN" not in result.stderr


def test_resume_continues_counters_epsilon_and_log(cartpole_run):
    run_dir, first = cartpole_run
    before = json.loads(first.stdout.strip().splitlines()[-1])
    result = run_here("--load", run_dir / "checkpoint.h5", "--steps", "500", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "replay memory restored: 1,500 transitions" in result.stdout
    after = json.loads(result.stdout.strip().splitlines()[-1])
    assert after["steps"] == before["steps"] + 500
    assert after["training_count"] == before["training_count"] + 500
    assert after["epsilon"] < before["epsilon"]
    with open(run_dir / "log.csv") as handle:
        episodes = [int(r["episode"]) for r in csv.DictReader(handle)]
    assert episodes == list(range(1, after["episodes"] + 1))


def test_evaluate_json_and_plot_command(cartpole_run):
    import signal
    run_dir, _ = cartpole_run
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    result = run_here("--load", run_dir / "checkpoint.h5", "--evaluate", "3", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    # the test's stop flag had the signals; the caller's handlers are back
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 3 and len(summary["scores"]) == 3
    assert {"mean", "std"} <= set(summary)
    assert " ± " in result.stdout
    (run_dir / "train_plot.png").unlink()
    plotted = run_here("plot", run_dir)
    assert plotted.returncode == 0 and (run_dir / "train_plot.png").exists()
    assert_user_error(run_here("plot", run_dir / "nothing"), "no log.csv")


def test_evaluate_0_is_refused_and_trains_nothing(cartpole_run):
    """`--evaluate 0` asks for no test: refused, where it once read as "not given" and went
    on to train and overwrite the checkpoint."""
    run_dir, _ = cartpole_run
    saved = (run_dir / "checkpoint.h5").read_bytes()
    assert_user_error(run_here("--load", run_dir / "checkpoint.h5", "--evaluate", "0"),
                      "--evaluate 0: the test episodes to play, at least 1")
    assert (run_dir / "checkpoint.h5").read_bytes() == saved


def test_checkpoint_of_another_env_is_refused(cartpole_run):
    run_dir, _ = cartpole_run
    assert_user_error(run_here("--load", run_dir / "checkpoint.h5", "--env", "Acrobot-v1",
                               "--evaluate", "1"), "(4,)", "(6,)")


def test_ms_pacman_smoke_and_resume(tmp_path):
    result = run_here("--steps", "300", "--seed", "1", "--run-dir", tmp_path,
                      "--set", "learn_start=100", "checkpoint_every=200")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "using ALE/MsPacman-v5 with frameskip=4, repeat_action_probability=0" in result.stdout
    assert "replay memory: 1,024 transitions" in result.stdout
    for name in ("checkpoint.h5", "preprocessed.png", "log.csv"):
        assert (tmp_path / name).exists(), name
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "100", "--json")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] == 400


def test_ctrl_c_saves_a_checkpoint_and_exits_0(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import ROOT
    process = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "--config", "cartpole",
                                "--run-dir", str(tmp_path), "--seed", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    for line in process.stdout:
        if line.startswith("Eps: 20 ") or time.time() > deadline:
            break
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, err[-2000:]
    assert "SIGINT: saving a checkpoint" in out
    assert (tmp_path / "checkpoint.h5").exists()
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--evaluate", "1")
    assert resumed.returncode == 0, resumed.stderr[-2000:]


def test_a_repeated_sigterm_still_saves_a_checkpoint_and_exits_0(tmp_path):
    """A supervisor and a dying parent (a sweep's Ray worker) may both send SIGTERM."""
    import signal
    running = Running("--config", "cartpole", "--run-dir", tmp_path, "--seed", "0", "--set",
                      "memory_size=2000000")  # a replay that takes a moment to save
    running.wait_for("Eps: 20 ")
    running.process.send_signal(signal.SIGTERM)
    running.wait_for("SIGTERM: saving")
    running.process.send_signal(signal.SIGTERM)  # while it saves
    code, out, err = running.finish()
    assert code == 0, err[-2000:]
    assert out.count("SIGTERM: saving a checkpoint") == 1 and "stopped at once" not in err
    assert (tmp_path / "checkpoint.h5").exists() and "checkpoint: " in out


def test_video_without_its_encoder_is_a_user_error(monkeypatch):
    import sys

    from keras_dqn import video
    from keras_dqn.errors import UserError
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if the extra were missing
    with pytest.raises(UserError, match=r"--video needs imageio-ffmpeg: pip install imageio-ffmpeg "):
        video.check_available()


def test_a_refused_start_leaves_no_empty_run_folder(tmp_path):
    run_dir = tmp_path / "new-run"
    assert_user_error(run_here("--env", "Pendulum-v1", "--config", "cartpole", "--run-dir",
                               run_dir), "discrete actions")
    assert not run_dir.exists()


def test_a_refused_start_leaves_no_run_folder(tmp_path):
    run_dir = tmp_path / "run"
    assert_user_error(run_here("--config", "cartpole", "--set", "memory_size=100000000000",
                               "--steps", "10", "--run-dir", run_dir), "is free")
    assert not run_dir.exists()


def test_a_network_keras_refuses_is_one_line_naming_the_settings():
    from keras_dqn import building
    from keras_dqn.car_racing import PLUGIN
    from keras_dqn.car_racing.settings import PRESET
    from keras_dqn.errors import UserError
    from keras_dqn.preprocessing import FramePipeline
    too_small = FramePipeline(None, 3, (20, 20), "uint8")  # car_cnn's pools need 96x96
    with pytest.raises(UserError, match=r"network=car_cnn cannot be built for states "
                                        r"\(3, 20, 20\).*check network"):
        building.build_agent(PLUGIN, PRESET.replace(seed=0), too_small, 5)


def test_learning_starts_once_the_memory_is_full_when_learn_start_equals_its_size(tmp_path):
    # episode ends take slots too: 64 slots never hold 64 transitions
    result = run_here("--config", "cartpole", "--steps", "100", "--seed", "0", "--run-dir",
                      tmp_path, "--set", "memory_size=64", "learn_start=64", "batch_size=8",
                      "tensorboard=0", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout.strip().splitlines()[-1])["training_count"] > 0


@pytest.mark.parametrize("setting", ["normalize_inputs=1", "crop_top=10", "crop_bottom=150"])
def test_a_setting_that_changes_what_the_network_computes_is_fixed_on_load(cartpole_run, setting):
    run_dir, _ = cartpole_run
    before = (run_dir / "checkpoint.h5").read_bytes()
    assert_user_error(run_here("--load", run_dir / "checkpoint.h5", "--steps", "10", "--set",
                               setting), setting.partition("=")[0], "network computes")
    assert (run_dir / "checkpoint.h5").read_bytes() == before


def test_the_same_value_of_a_fixed_setting_is_accepted_on_load(cartpole_run):
    run_dir, _ = cartpole_run
    result = run_here("--load", run_dir / "checkpoint.h5", "--evaluate", "1", "--set",
                      "normalize_inputs=0", "dueling=0")
    assert result.returncode == 0, result.stderr[-2000:]


def test_training_from_a_best_file_never_overwrites_the_run(tmp_path):
    run_dir = tmp_path / "run"
    trained = run_here("--config", "cartpole", "--steps", "600", "--seed", "0", "--run-dir",
                       run_dir, "--set", "tensorboard=0", "eval_every=300", "eval_episodes=2",
                       "learn_start=100")
    assert trained.returncode == 0, trained.stderr[-2000:]
    best = next(run_dir.glob("*_best.h5"))
    saved = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    refused = run_here("--load", best, "--steps", "100")
    assert_user_error(refused, "overwrite", f"--load {run_dir / 'checkpoint.h5'}", "--run-dir")
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == saved
    # a fresh start in the used folder is refused the same way, even with only a best file
    assert_user_error(run_here("--config", "cartpole", "--steps", "10", "--run-dir", run_dir),
                      "already holds a run")
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == saved
    only_best = tmp_path / "only-best"
    only_best.mkdir()
    (only_best / best.name).write_bytes(best.read_bytes())
    assert_user_error(run_here("--config", "cartpole", "--steps", "10", "--run-dir", only_best),
                      "already holds a run", best.name)
    # going on from the best weights in a new folder is allowed
    branch = tmp_path / "branch"
    result = run_here("--load", best, "--steps", "100", "--run-dir", branch, "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["checkpoint"] == str(branch / "checkpoint.h5")
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == saved


def test_a_stopped_evaluate_says_so_and_is_not_a_result(cartpole_run):
    import signal
    run_dir, _ = cartpole_run
    test = Running("--load", run_dir / "checkpoint.h5", "--evaluate", 1_000_000, "--json")
    test.wait_for("resumed ")
    time.sleep(1.5)  # inside the test: CartPole games of about 10 steps
    test.send(signal.SIGINT)
    code, out, err = test.finish()
    assert code == 130, err[-2000:]
    assert "SIGINT: stopping the test (nothing to save)" in out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["complete"] is False and summary["requested_episodes"] == 1_000_000
    assert 0 < summary["episodes"] < 1_000_000
    line = next(line for line in out.splitlines() if line.startswith("test"))
    assert "stopped before its 1000000 episodes were played" in line and "not a result" in line
    assert f"over {summary['episodes']} episodes" in line


def test_a_final_test_stopped_before_its_end_is_never_solved(tmp_path):
    import signal
    # a 1,000,000-episode final test after 300 steps: SIGINT lands inside it
    run = Running("--config", "cartpole", "--seed", "0", "--run-dir", tmp_path, "--steps", 300,
                  "--json", "--set", "tensorboard=0", "final_eval_episodes=1000000")
    run.wait_for("checkpoint: ")
    time.sleep(2)
    run.send(signal.SIGINT)
    code, out, err = run.finish()
    assert code == 0, err[-2000:]  # the run's checkpoint is saved: a stopped run exits 0
    summary = json.loads(out.strip().splitlines()[-1])
    final = summary["final_eval"]
    assert final["complete"] is False and final["solved"] is False and summary["interrupted"]
    line = next(line for line in out.splitlines() if line.startswith("Final evaluation"))
    assert "not a result" in line and "solved" not in line


def test_ctrl_c_during_start_up_says_what_happened(tmp_path):
    import signal
    run = Running("--config", "cartpole", "--run-dir", tmp_path / "run", "--steps", 100)
    run.wait_for("replay memory: ")  # printed just before TensorFlow is imported
    run.send(signal.SIGINT)
    code, _, err = run.finish()
    assert code == 130 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == ("stopped during start-up (interrupted); nothing "
                                            "was written")
    assert not (tmp_path / "run").exists()


def test_nature_preset_builds_and_steps(tmp_path):
    result = run_here("--config", "nature", "--steps", "150", "--seed", "0", "--run-dir",
                      tmp_path, "--set", "memory_size=2000", "learn_start=100", "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 150 and summary["training_count"] == (150 - 100) // 4 + 1
    from keras_dqn import checkpoint
    _, settings = checkpoint.inspect(tmp_path / "checkpoint.h5")
    assert (settings.env_id, settings.loss, settings.life_loss_terminal) == (
        "ALE/MsPacman-v5", "huber", True)


def test_video_records_every_evaluation_and_final_test_episode(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")  # CI installs the video extra
    result = run_here("--config", "cartpole", "--steps", "200", "--seed", "0", "--run-dir",
                      tmp_path, "--video", "--json", "--set", "tensorboard=0", "eval_every=100",
                      "eval_episodes=2", "final_eval_episodes=2", "learn_start=50", "video_every=0",
                      timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    videos = tmp_path / "videos"
    names = sorted(p.name for p in videos.glob("*.mp4"))
    # two evaluations of two episodes (the eval env's episodes are numbered on), two test ones
    assert names == ["eval-episode-0.mp4", "eval-episode-1.mp4", "eval-episode-2.mp4",
                     "eval-episode-3.mp4", "final-test-episode-0.mp4",
                     "final-test-episode-1.mp4"], names
    for index, score in enumerate(summary["final_eval"]["scores"]):  # CartPole: 1 per step
        path = videos / f"final-test-episode-{index}.mp4"
        assert path.stat().st_size > 0
        reader = imageio_ffmpeg.read_frames(str(path))
        meta = next(reader)
        frames = sum(1 for _ in reader)
        assert frames == int(score) + 1  # the reset frame, then one per step
        assert meta["size"] == (600, 400) and meta["fps"] == 50
    # a later test of the same checkpoint numbers on: no recording is overwritten
    for first in (0, 2):
        tested = run_here("--load", tmp_path / "checkpoint.h5", "--evaluate", "2", "--video")
        assert tested.returncode == 0, tested.stderr[-2000:]
        assert {f"test-episode-{first}.mp4", f"test-episode-{first + 1}.mp4"} <= {
            p.name for p in videos.glob("test-*.mp4")}
    assert len(list(videos.glob("*.mp4"))) == len(names) + 4
    assert not list(videos.glob(".*"))  # no unfinished file left


def test_video_with_nothing_to_record_is_a_user_error(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    assert_user_error(run_here("--config", "cartpole", "--video", "--steps", "10", "--run-dir",
                               tmp_path / "run", "--set", "video_every=0"), "none of them")
    assert not (tmp_path / "run").exists()


def recorded_frames(path):
    import imageio_ffmpeg
    reader = imageio_ffmpeg.read_frames(str(path))
    next(reader)
    return sum(1 for _ in reader)


def training_videos(run_dir):
    """{episode number: frames} of the run's train-episode-K.mp4 files, and its log's
    {episode: steps}."""
    from keras_dqn import plotting
    files = {int(p.stem.rsplit("-", 1)[1]): recorded_frames(p)
             for p in (run_dir / "videos").glob("train-episode-*.mp4")}
    steps = {int(r["episode"]): int(r["episode_steps"]) for r in plotting.read_log(run_dir / "log.csv")}
    return files, steps


def test_video_records_every_nth_training_game_named_by_its_episode(tmp_path):
    pytest.importorskip("imageio_ffmpeg")  # CI installs the video extra
    common = ["--video", "--json", "--set", "tensorboard=0", "video_every=3", "learn_start=50"]
    first = run_here("--config", "cartpole", "--steps", "250", "--seed", "0", "--run-dir",
                     tmp_path, *common, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    done = json.loads(first.stdout.strip().splitlines()[-1])["episodes"]
    files, steps = training_videos(tmp_path)
    assert sorted(files) == [n for n in range(1, done + 1) if (n - 1) % 3 == 0]
    assert all(files[n] == steps[n] + 1 for n in files)  # the reset frame, then one per step
    # a resumed run numbers on from the run's games, here recording every one; the game it
    # resumes mid-way (number done + 1) is not recorded, as its video would start mid-game
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "250", *common,
                       "video_every=1", timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed the game in progress" in resumed.stdout
    total = json.loads(resumed.stdout.strip().splitlines()[-1])["episodes"]
    files, steps = training_videos(tmp_path)
    assert sorted(files) == [n for n in range(1, done + 1) if (n - 1) % 3 == 0] + list(
        range(done + 2, total + 1))
    assert all(files[n] == steps[n] + 1 for n in files)
    # every k-th game counts the run's games, not this invocation's: with total not a
    # multiple of k, game total + 1 is not due and the first recorded one is the next due
    k = next(k for k in range(2, 8) if total % k)
    again = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "150", *common,
                     f"video_every={k}", "--json", timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    last = json.loads(again.stdout.strip().splitlines()[-1])["episodes"]
    files, steps = training_videos(tmp_path)
    assert [n for n in sorted(files) if n > total] == [
        n for n in range(total + 2, last + 1) if (n - 1) % k == 0]
    assert all(files[n] == steps[n] + 1 for n in files)
    assert not list((tmp_path / "videos").glob(".*"))  # nothing held or unfinished is left


def test_video_of_parallel_envs_records_the_first_envs_games_by_their_episode(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    result = run_here("--config", "cartpole", "--steps", "300", "--seed", "0", "--run-dir",
                      tmp_path, "--video", "--set", "tensorboard=0", "video_every=2",
                      "num_envs=2", "learn_start=50", timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    files, steps = training_videos(tmp_path)
    # every other game of lane 0, each file under the number its game has in the log
    assert len(files) >= 3
    assert all(files[n] == steps[n] + 1 for n in files), (files, steps)


def test_resume_with_two_envs_continues_counters_replay_and_log(tmp_path):
    # a fresh process: that it ends, exit 0, after its env workers and learner thread is tested
    first = run_main("--config", "cartpole", "--steps", "300", "--seed", "0", "--run-dir",
                     tmp_path, "--json", "--set", "num_envs=2", "tensorboard=0",
                     "learn_start=100", "learner_thread=1", timeout=180)
    assert first.returncode == 0, first.stderr[-2000:]
    before = json.loads(first.stdout.strip().splitlines()[-1])
    resumed = run_here("--load", tmp_path / "checkpoint.h5", "--steps", "200", "--json",
                       timeout=180)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    after = json.loads(resumed.stdout.strip().splitlines()[-1])
    assert "replay memory restored: " in resumed.stdout and "2 envs" in resumed.stdout
    restored = int(resumed.stdout.split("replay memory restored: ")[1].split()[0].replace(",", ""))
    assert restored == 300  # every step of both lanes came back
    assert after["steps"] == 500 and after["training_count"] > before["training_count"]
    with open(tmp_path / "log.csv") as handle:
        episodes = [int(r["episode"]) for r in csv.DictReader(handle)]
    assert episodes == list(range(1, after["episodes"] + 1))


def test_a_final_test_on_the_thesis_alias_id_ends_cleanly(tmp_path):
    # MsPacmanDeterministic-v4 is an alias: the threshold lookup must use the id it maps to
    result = run_here("--steps", "100", "--seed", "0", "--run-dir", tmp_path, "--json", "--set",
                      "eval_every=0", "final_eval_episodes=1", "learn_start=100", "plot_every=0",
                      timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    final = json.loads(result.stdout.strip().splitlines()[-1])["final_eval"]
    assert final["complete"] and final["episodes"] == 1 and "solved" not in final


def test_help_lists_every_preset_with_its_line():
    from keras_dqn.presets import PRESET_NOTES
    result = run_here("--help")
    assert result.returncode == 0
    for name, note in [*PRESET_NOTES.items(), ("car_racing", "report 003"),
                       ("car_racing_fast", "report 003 tuned")]:
        assert any(line.split()[:1] == [name] and note in line
                   for line in result.stdout.splitlines()), name


def test_show_prints_the_preset_with_set_applied_and_exits_0(tmp_path):
    result = run_here("--config", "cartpole", "--set", "batch_size=7", "--show", "--set",
                      "learning_rate=0.5", cwd=tmp_path)  # a repeated --set adds to the first
    assert result.returncode == 0 and result.stderr == ""
    lines = result.stdout.splitlines()
    assert lines[0].startswith("--config cartpole (core report): every setting")
    assert any(line.split()[:3] == ["*", "batch_size", "7"] and "thesis BATCH_SIZE" in line
               for line in lines)
    assert any(line.split()[:3] == ["*", "learning_rate", "0.5"] for line in lines)
    assert any(line.split()[:2] == ["seed", "none"] for line in lines)  # no seed drawn
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_misspelt_preset_or_setting_gets_a_suggestion():
    assert_user_error(run_here("--config", "atari10k"), "did you mean atari100k?")
    assert_user_error(run_here("--set", "lerning_rate=1"), "did you mean learning_rate?")


@pytest.mark.parametrize("system", ["macOS", "Windows"])
def test_the_memory_check_is_skipped_where_the_os_does_not_say(system, monkeypatch, capsys):
    """No /proc/meminfo on macOS and Windows; macOS's sysconf lacks SC_AVPHYS_PAGES (ValueError)
    and Windows has no os.sysconf at all: the replay's size is still printed, and the run goes
    on instead of failing at its first line."""
    import builtins
    from keras_dqn import replay_memory
    from keras_dqn.presets import preset
    from keras_dqn.environment import make_gym_env
    real_open = builtins.open

    def no_proc(path, *args, **kwargs):
        if str(path).startswith("/proc/"):
            raise FileNotFoundError(2, "No such file or directory", str(path))
        return real_open(path, *args, **kwargs)
    monkeypatch.setattr(builtins, "open", no_proc)
    if system == "macOS":
        def sysconf(name):
            if name == "SC_AVPHYS_PAGES":
                raise ValueError("unrecognized configuration name")
            return 4096
        monkeypatch.setattr(replay_memory.os, "sysconf", sysconf)
    else:
        monkeypatch.delattr(replay_memory.os, "sysconf")
    assert replay_memory.available_memory() is None
    config = preset("cartpole")
    env, pipeline = make_gym_env(config)
    env.close()
    replay_memory.check_memory(config, pipeline)
    assert "replay memory: 50,000 transitions" in capsys.readouterr().out


HEADER = "episode,steps,episode_steps,score,epsilon,loss,training_count,avg100,wall_time\n"


@pytest.mark.parametrize("log, fragment", [
    ("episode,steps\n1,2\n", "line 2: not a row of this tool's log.csv"),  # a missing column
    (HEADER + "1,10,10,ten,0.9,0.1,1,10,1.0\n", "line 2: not a row"),  # text in a number
    (HEADER + "1,10,10\n", "line 2: not a row"),  # a short row
    (b"\x80\x81\x82\xff" * 8, "not readable as a log.csv"),  # binary bytes
    (None, "not readable as a log.csv (Is a directory)"),  # a folder named log.csv
])
def test_plot_of_a_malformed_log_is_one_line(tmp_path, log, fragment):
    path = tmp_path / "log.csv"
    if log is None:
        path.mkdir()
    else:
        path.write_bytes(log if isinstance(log, bytes) else log.encode())
    assert_user_error(run_here("plot", tmp_path), fragment)
    assert not list(tmp_path.glob("*.png"))


def test_plot_into_a_missing_folder_is_one_line(cartpole_run, tmp_path):
    run_dir, _ = cartpole_run
    assert_user_error(run_here("plot", run_dir, run_dir, "--out", tmp_path / "no" / "x.png"),
                      "plot not written", "No such file or directory")
