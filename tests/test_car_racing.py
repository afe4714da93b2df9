"""Report 003 on CarRacing-v3: real env frames, the real network, the command line."""
import csv
import json

import numpy as np
import pytest

import subprocess
import sys

from keras_dqn.car_racing import PLUGIN
from keras_dqn.car_racing.car_dqn import (ALL_ACTIONS, SELECTED_ACTIONS, EarlyStop, SkipPenalty,
                                gas_weights, learn_reward, make_car_env, visited_tiles)
from keras_dqn.car_racing.processimage import BAR_ROWS, LUMA, grass_mask, processimage
from keras_dqn.car_racing.settings import FAST, PRESET as CAR
from tests.conftest import ROOT, run_here, training_parts
from tests.test_cli import assert_user_error


def run_car(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "car_racing", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def driving_frame():
    import gymnasium as gym
    env = gym.make("CarRacing-v3")
    env.reset(seed=0)
    for _ in range(60):  # past the zoom-in, the car on the road, the score showing
        frame, *_ = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
    env.close()
    return frame


def test_processimage_on_a_real_frame(driving_frame):
    grey = processimage(driving_frame)
    assert grey.shape == (96, 96) and grey.dtype == np.uint8
    grass = grass_mask(driving_frame)
    assert grass.mean() > 0.3  # this view is mostly grass
    assert (grey[grass] == 255).all()
    assert (grey[BAR_ROWS] == 0).all() and (grey[BAR_ROWS].shape == (12, 96))
    bar = driving_frame[84:96]
    assert (bar[:, :13].max() > 200) and (bar[:, 13:].max() > 0)  # digits and indicators
    assert grey[:84].max() > 0
    road = (driving_frame == [102, 102, 102]).all(axis=-1)  # road tiles of the default colours
    assert road.any() and abs(int(np.median(grey[road])) - 102) <= 2


def test_the_score_mask_keeps_the_indicators(driving_frame):
    score = processimage(driving_frame, mask="score")
    digits = (slice(84, 96), slice(0, 11))  # measured on CarRacing-v3's frames
    assert driving_frame[digits].max() > 100 and (score[digits] == 0).all()  # digits gone
    assert driving_frame[84:96, 11].max() == 0  # the gap between the digits and the speed
    assert driving_frame[84:96, 12:].max() > 200  # the indicators are drawn (the car moves)
    expected = (driving_frame.astype(np.float32) @ LUMA).astype(np.uint8)
    expected[grass_mask(driving_frame)] = 255
    expected[digits] = 0
    assert (score == expected).all()  # everything else, the indicators too, as without a mask
    # the setting reaches the env's frames, and the presets keep the indicators
    for config, kept in ((CAR.replace(mask="bar"), False), (CAR, True), (FAST, True)):
        env, pipeline = make_car_env(config)
        env.close()
        assert (pipeline.reset(driving_frame)[-1][BAR_ROWS].max() > 0) == kept


def test_action_tables_are_appendix_b():
    assert ALL_ACTIONS.tolist() == [
        [-1, 1, 0.5], [-1, 1, 0], [-1, 0, 0.5], [-1, 0, 0], [0, 1, 0.5], [0, 1, 0],
        [0, 0, 0.5], [0, 0, 0], [1, 1, 0.5], [1, 1, 0], [1, 0, 0.5], [1, 0, 0]]
    assert SELECTED_ACTIONS.tolist() == [[-1, 0, 0], [0, 1, 0], [0, 0, 0.5], [0, 0, 0], [1, 0, 0]]
    for count in (5, 12):
        env, _ = make_car_env(CAR.replace(car_actions=count))
        assert env.action_space.n == count
        env.close()


def test_gas_biased_exploration_frequencies(tiny_config):
    from keras_dqn.agent import Agent
    weights = gas_weights(CAR, 5)
    assert weights[1] == pytest.approx(15 / 19)  # [0, 1, 0] weighs 15, the other four 1
    twelve = gas_weights(CAR.replace(car_actions=12), 12)
    assert np.flatnonzero(twelve == twelve.max()).tolist() == [1, 5, 9]  # gas, no brake
    agent = Agent(5, input_dimension=(4,), memory_size=64, batch_size=8, config=tiny_config,
                  exploration=lambda config, total_action: gas_weights(CAR, total_action))
    draws = np.bincount([agent.random_action() for _ in range(20000)], minlength=5) / 20000
    assert draws[1] == pytest.approx(15 / 19, abs=0.01)
    assert draws[[0, 2, 3, 4]] == pytest.approx([1 / 19] * 4, abs=0.01)
    uniform = Agent(5, input_dimension=(4,), memory_size=64, batch_size=8, config=tiny_config)
    assert gas_weights(CAR.replace(exploration="uniform"), 5) is None
    assert np.bincount([uniform.random_action() for _ in range(5000)]).min() > 900


def test_network_is_appendix_c():
    from keras_dqn.network import DeepQNetwork
    net = DeepQNetwork(5, learning_rate=CAR.learning_rate, input_dimension=(3, 96, 96),
                       batch_size=64, discount_factor=0.95, config=CAR,
                       builders=PLUGIN.networks)
    shapes = {layer.name: tuple(layer.output.shape[1:]) for layer in net.model.layers}
    assert shapes["conv1"] == (23, 23, 8) and shapes["pool1"] == (12, 12, 8)
    assert shapes["conv2"] == (10, 10, 16) and shapes["pool2"] == (5, 5, 16)
    assert shapes["flatten"] == (400,) and shapes["q_values"] == (5,)
    assert [layer.units for layer in net.model.layers if hasattr(layer, "units")] == [400, 5]
    assert len(net.model.losses) == 4 and all(float(loss) > 0 for loss in net.model.losses)
    schedule = net.optimizer.learning_rate_schedule if hasattr(
        net.optimizer, "learning_rate_schedule") else net.optimizer._learning_rate
    for step, expected in ((0, 0.001), (200_000, 0.0007), (400_000, 0.00049)):
        assert float(schedule(step)) == pytest.approx(expected, rel=1e-5)
    dropout = DeepQNetwork(5, input_dimension=(3, 96, 96), config=CAR.replace(dropout=0.5),
                           builders=PLUGIN.networks)
    assert any(layer.__class__.__name__ == "Dropout" for layer in dropout.model.layers)


def test_early_stop_after_8_negative_rewards():
    env, _ = make_car_env(CAR)
    env.reset(seed=0)
    ends = []
    for step in range(1, 40):
        _, reward, terminated, truncated, info = env.step(3)  # [0, 0, 0]: the car stands still
        ends.append((step, reward, terminated, info.get("early_stop", False)))
        if terminated or truncated:
            break
    env.close()
    # 10 steps of grace (the report's code), then 8 consecutive -0.3 (3 frames of -0.1 each)
    assert ends[-1][0] == 10 + 8 and ends[-1][2] and ends[-1][3]
    assert all(reward < 0 for _, reward, _, _ in ends[10:])
    evaluation, _ = make_car_env(CAR, for_eval=True)  # tests play whole episodes
    assert not isinstance(evaluation, EarlyStop)
    evaluation.close()


def test_reward_increment_rule():
    assert learn_reward(CAR, 3.2, 10) == pytest.approx(3.2 + 0.2 * 10)  # a tile: increment
    assert learn_reward(CAR, -0.3, 10) == pytest.approx(-0.3)  # no tile: unchanged
    every = CAR.replace(reward_increment_on="all")
    assert learn_reward(every, -0.3, 10) == pytest.approx(-0.3 + 2.0)
    assert learn_reward(CAR.replace(reward_increment=0.0), 3.2, 10) == pytest.approx(3.2)


def test_the_skip_penalty_marks_a_cut_corner_in_training_only():
    env, _ = make_car_env(CAR.replace(skip_penalty=50.0))
    env.reset(seed=0)
    car = env.unwrapped
    car.road[-1].road_visited = True  # spun back over the start line: the lap's last tile
    for _ in range(30):  # gas down the first straight: every tile in order
        _, _, _, _, info = env.step(1)
        assert "learn_penalty" not in info
    furthest = max(visited_tiles(car)[:-1])
    car.road[furthest + 2].road_visited = True  # a wheel on the next tiles out of order: no cost
    _, reward, *_, info = env.step(3)
    assert "learn_penalty" not in info
    car.road[furthest + 6].road_visited = True  # 3 tiles left behind: a cut corner
    _, reward, *_, info = env.step(3)
    assert info["learn_penalty"] == 50.0 and reward == pytest.approx(-0.3)  # the env's reward
    _, _, *_, info = env.step(3)
    assert "learn_penalty" not in info  # once per step that leaves tiles behind
    env.close()
    for config, for_eval in ((CAR, False), (CAR.replace(skip_penalty=50.0), True)):
        other, _ = make_car_env(config, for_eval=for_eval)  # off by default; tests never pay it
        layers = [other]
        while hasattr(layers[-1], "env"):
            layers.append(layers[-1].env)
        assert not any(isinstance(layer, SkipPenalty) for layer in layers)
        other.close()


def test_a_learn_penalty_reaches_its_lane_through_a_vector_env():
    """The batched infos of Gymnasium's vector envs (the 2 worker envs batch them alike),
    read back per lane as the loop reads them: on a step, and on an episode's last step."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode, SyncVectorEnv
    from keras_dqn.vector_env import _lane_info

    class Marked(gym.Wrapper):  # lane 1 marks every step; CartPole ends soon on action 0
        def __init__(self, env, lane):
            super().__init__(env)
            self.lane = lane

        def step(self, action):
            *out, info = self.env.step(action)
            return (*out, {**info, "learn_penalty": 7.0} if self.lane else info)

    vector = SyncVectorEnv([lambda lane=lane: Marked(gym.make("CartPole-v1"), lane)
                            for lane in (0, 1)], autoreset_mode=AutoresetMode.SAME_STEP)
    vector.reset(seed=0)
    seen = []
    for _ in range(60):
        *_, terminated, truncated, infos = vector.step(np.zeros(2, np.int64))
        if terminated[1] or truncated[1]:
            seen.append(("end", _lane_info(infos["final_info"], 1).get("learn_penalty"),
                         _lane_info(infos.get("final_info", {}), 0).get("learn_penalty")))
            break
        seen.append(("step", _lane_info(infos, 1).get("learn_penalty"),
                     _lane_info(infos, 0).get("learn_penalty")))
    vector.close()
    assert seen[-1][0] == "end" and all(row[1:] == (7.0, None) for row in seen)


@pytest.fixture(scope="module")
def car_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("car")
    result = run_here("--steps", "300", "--seed", "0", "--run-dir", run_dir, "--json", "--set",
                      "memory_size=2000", "learn_start=100", "eval_every=0", "plot_every=0",
                      module="car_racing")
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir, result


def test_cli_smoke_run_writes_everything(car_run):
    run_dir, result = car_run
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 300 and summary["training_count"] > 0
    for name in ("checkpoint.h5", "checkpoint.replay.npz", "log.csv", "car_training.png",
                 "train_plot.png", "preprocessed.png"):
        assert (run_dir / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(run_dir / "log.csv")))
    assert rows and {"episode", "score", "steps", "epsilon", "avg100"} <= set(rows[0])
    assert "2 envs" in result.stdout


def test_the_replay_holds_the_increment_and_the_log_the_raw_score(tmp_path):
    """Through the real loop (one env): every stored reward is the env's, plus 0.2 x the step
    in the episode where the env paid a tile, less the skip penalty where a corner was cut
    (two are, by hand); each logged score is the env's own sum."""
    from keras_dqn import training
    config = CAR.replace(num_envs=1, seed=0, memory_size=2000, learn_start=2000, eval_every=0,
                         plot_every=0, tensorboard=False, checkpoint_every=10 ** 9,
                         skip_penalty=50.0)
    agent, envs, run = training_parts(config, tmp_path, PLUGIN)
    raw, ends, penalties = [], [], []
    stepped = envs.step_wait

    def recorded():  # the env's own rewards, as the loop receives them
        if len(raw) in (40, 90):
            car = envs.env.unwrapped
            car.road[max(visited_tiles(car)) + 10].road_visited = True
        steps = stepped()
        raw.append(steps[0].reward)
        ends.append(steps[0].ended)
        penalties.append(steps[0].info.get("learn_penalty", 0.0))
        return steps
    envs.step_wait = recorded
    try:
        training.train(agent, envs, config, run, steps=150, learn_reward=PLUGIN.learn_reward)
    finally:
        envs.close()
    expected, episode = [], 0
    for reward, ended, penalty in zip(raw, ends, penalties):
        episode += 1
        expected.append((reward + 0.2 * episode if reward > 0 else reward) - penalty)
        if ended:
            episode = 0
    memory = agent.memory
    stored = memory.rewards[:memory.count][memory.valid[:memory.count]]
    assert len(stored) == len(raw) and (np.asarray(raw) > 0).any()
    assert sum(penalties) >= 50.0  # the cut corners were paid for
    assert stored == pytest.approx(np.asarray(expected, np.float32), abs=1e-4)
    scores = [float(r["score"]) for r in csv.DictReader(open(tmp_path / "log.csv"))]
    boundaries = np.flatnonzero(ends) + 1
    assert scores and scores == pytest.approx(
        [sum(part) for part in np.split(np.asarray(raw), boundaries)[:len(scores)]])


def test_results_and_resume(car_run, tmp_path):
    run_dir, _ = car_run
    result = run_here("results", "--load", run_dir / "checkpoint.h5", "--episodes", "3",
                      "--out", tmp_path, "--json", module="car_racing")
    assert result.returncode == 0, result.stderr[-3000:]
    assert " ± " in result.stdout
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 3 and len(summary["scores"]) == 3
    assert summary["median"] == pytest.approx(np.median(summary["scores"]))
    assert summary["min"] == min(summary["scores"]) and summary["max"] == max(summary["scores"])
    assert f"median {np.median(summary['scores']):.1f}" in result.stdout
    for name in ("test_scores.png", "test_histogram.png", "test_scores.csv"):
        assert (tmp_path / name).stat().st_size > 0
    resumed = run_here("--load", run_dir / "checkpoint.h5", "--steps", "40", "--json",
                       module="car_racing")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "replay memory restored" in resumed.stdout
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] == 340


def test_a_checkpoint_from_before_the_mask_setting_loads_with_the_bar_black(car_run, tmp_path):
    import shutil
    import h5py
    from keras_dqn import checkpoint
    path = shutil.copy(car_run[0] / "checkpoint.h5", tmp_path / "old.h5")
    with h5py.File(path, "a") as handle:  # as runs saved it before the setting existed
        group = handle[checkpoint.GROUP]
        settings = json.loads(group.attrs["settings"])
        assert settings.pop("mask") == "score"  # the preset's
        group.attrs["settings"] = json.dumps(settings)
        group.attrs["crc32"] = checkpoint._checksum(handle)
    _, loaded = checkpoint.inspect(path, {PLUGIN.name: PLUGIN})
    assert loaded.mask == "bar" and loaded.memory_size == 2000  # the rest as the run saved it


def test_the_car_settings_that_shape_its_network_are_fixed_on_load(car_run):
    run_dir, _ = car_run
    for setting in ("dropout=0.5", "car_actions=12", "mask=bar"):
        result = run_here("--load", run_dir / "checkpoint.h5", "--steps", "10", "--set", setting,
                          module="car_racing")
        assert result.returncode == 2 and "network computes" in result.stderr, result.stderr
    # main.py finds the car report by the name its checkpoint gives (its lazy table)
    result = run_here("--load", run_dir / "checkpoint.h5", "--steps", "10", "--set",
                      "car_actions=12")
    assert result.returncode == 2 and "car_actions: changes what" in result.stderr, result.stderr


@pytest.mark.parametrize("args, fragment", [
    (["--set", "car_actions=7"], "choose one of 5, 12"),
    (["--env", "CartPole-v1"], "drives CarRacing"),
    (["results", "--load", "nothing.h5"], "no such checkpoint"),
    (["results", "--episodes", "0", "--load", "x.h5"], "at least 1"),
    (["plot", "/nonexistent"], "no log.csv"),
    (["plot", "/nonexistent", "--out", "x.png"], "give two or more run folders"),
])
def test_car_user_errors(args, fragment):
    assert_user_error(run_here(*args, module="car_racing"), fragment)


def test_a_car_refusal_from_a_fresh_process_is_one_line_and_exit_2():
    assert_user_error(run_car("--set", "car_actions=7"), "choose one of 5, 12")


def test_best_by_avg100_keeps_best_h5_instead_of_the_evaluations_best():
    from keras_dqn import callbacks
    from keras_dqn.car_racing.best import KeepBestAverage, callbacks as car_callbacks
    standard = callbacks.standard(CAR, eval_env=(None, None))
    chosen = car_callbacks(CAR, standard)
    evaluations = next(c for c in chosen if isinstance(c, callbacks.Evaluations))
    assert not evaluations.keep_best and isinstance(chosen[-1], KeepBestAverage)
    by_eval = car_callbacks(CAR.replace(best_by="eval"), callbacks.standard(CAR, (None, None)))
    assert not any(isinstance(c, KeepBestAverage) for c in by_eval)
    assert next(c for c in by_eval if isinstance(c, callbacks.Evaluations)).keep_best


def test_the_comparison_plots_by_episode_or_by_agent_steps(car_run, tmp_path, monkeypatch):
    from keras_dqn.car_racing.plot import average_curve
    run_dir, _ = car_run
    rows = list(csv.DictReader(open(run_dir / "log.csv")))
    episodes, average = average_curve(run_dir)
    steps, same = average_curve(run_dir, by="steps")
    assert list(episodes) == list(range(1, len(rows) + 1))
    assert list(steps) == [int(r["steps"]) for r in rows] and steps[-1] > len(rows)
    assert average[-1] == pytest.approx(np.mean([float(r["score"]) for r in rows][-100:]))
    assert list(same) == list(average)
    from keras_dqn.car_racing import plot
    from keras_dqn.car_racing.__main__ import plot as plot_command
    axes = []
    monkeypatch.setattr(plot.plt, "close", lambda fig: axes.extend(fig.axes))  # keep the figure
    out = tmp_path / "compare.png"
    assert plot_command([str(run_dir), str(run_dir), "--by", "steps", "--out", str(out)]) == 0
    compare = next(ax for ax in axes if ax.get_xlabel() == "agent steps")
    assert list(compare.lines[0].get_xdata()) == list(steps) and out.stat().st_size > 0
    assert "give two or more" in run_here("plot", run_dir, "--by", "steps",
                                          module="car_racing").stderr


def test_the_fast_preset_keeps_the_report_and_changes_only_its_levers():
    from dataclasses import asdict
    from keras_dqn.car_racing.settings import FAST, PRESETS
    assert PRESETS["car_racing"] is CAR and PRESETS["car_racing_fast"] is FAST
    faithful, fast = asdict(CAR), asdict(FAST)
    changed = {name for name in faithful if faithful[name] != fast[name]}
    assert changed == {"dueling", "double_dqn", "n_step", "train_every", "lr_decay_rate",
                       "lr_decay_steps", "learner_thread", "precision", "best_by",
                       "eval_every", "eval_episodes", "max_steps"}
    # the report's own values (appendix D) stay in the faithful preset
    assert (CAR.dueling, CAR.double_dqn, CAR.n_step, CAR.train_every) == (False, False, 1, 1)
    assert (CAR.lr_decay_rate, CAR.lr_decay_steps, CAR.best_by) == (0.7, 200_000, "avg100")


def test_the_fast_preset_trains_resumes_and_keeps_its_best_by_evaluation(tmp_path):
    run_dir = tmp_path / "fast"
    small = ("memory_size=2000", "learn_start=100", "eval_every=150", "eval_episodes=1",
             "plot_every=0")
    result = run_here("--config", "car_racing_fast", "--steps", "300", "--seed", "0",
                      "--run-dir", run_dir, "--json", "--set", *small, module="car_racing")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 300 and summary["training_count"] > 0
    assert 0 < summary["training_count"] <= (300 - 100) // 2 + 1  # one every 2 agent steps
    assert list(run_dir.glob("*_best.h5")) and not (run_dir / "best.h5").exists()
    import keras
    model = keras.models.load_model(run_dir / "checkpoint.h5", compile=False)
    names = [layer.name for layer in model.layers]
    assert "conv1" in names and {"value", "advantage"} <= set(names), names
    resumed = run_here("--load", run_dir / "checkpoint.h5", "--steps", "40", "--json",
                       module="car_racing")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] == 340


def test_the_lap_bench_plays_the_tests_own_episodes(car_run, tmp_path):
    checkpoint = car_run[0] / "checkpoint.h5"
    test = run_here("results", "--load", checkpoint, "--episodes", "2", "--out", tmp_path,
                    "--json", module="car_racing")
    laps = run_here("--load", checkpoint, "--episodes", "2", module="bench.car_racing_laps")
    assert test.returncode == 0 and laps.returncode == 0, laps.stderr[-3000:]
    summary = json.loads(laps.stdout.strip().splitlines()[-1])
    assert summary["scores"] == json.loads(test.stdout.strip().splitlines()[-1])["scores"]
    assert sum(row["episodes"] for row in summary["classes"].values()) == 2
    wrong = subprocess.run([sys.executable, "bench/car_racing_laps.py", "--load", checkpoint,
                            "--episodes", "2", "--trace", "3"], capture_output=True,
                           text=True, cwd=ROOT, timeout=240)  # the script, as the README runs it
    assert_user_error(wrong, "error: --trace [3]")
