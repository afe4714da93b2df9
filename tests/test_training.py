"""The training loop and `evaluate`, driven directly with real envs and real Keras models."""
import csv

import numpy as np
import pytest

from keras_dqn import callbacks
from keras_dqn import evaluation
from keras_dqn import training
from keras_dqn.presets import preset
from tests.conftest import run_here, training_parts


class Stopped:
    requested = True


def test_an_evaluation_that_finished_no_episode_reports_no_score(tmp_path):
    config = preset("cartpole").replace(hidden_units=(8,), seed=0)
    agent, envs, _ = training_parts(config, tmp_path)
    env, pipeline = envs.env, envs.pipeline
    result = evaluation.evaluate(agent, env, pipeline, episodes=5, stop=Stopped())
    envs.close()
    assert result["episodes"] == 0 and result["complete"] is False
    assert result["mean"] is None and result["std"] is None and result["scores"] == []
    line = evaluation.describe(result)
    assert "no episode finished" in line and "not a result" in line


class StopAtGameOver:
    """A stop that arrives on the last step of the first game."""

    def __init__(self, env):
        self.env, self.requested = env, False
        stepped = env.step

        def step(action):
            result = stepped(action)
            self.requested = self.requested or result[2] or result[3]
            return result
        env.step = step


class StopAfterSteps:
    """A stop that arrives after `steps` env steps."""

    def __init__(self, env, steps):
        self.requested, self.left = False, steps
        stepped = env.step

        def step(action):
            self.left -= 1
            self.requested = self.requested or self.left <= 0
            return stepped(action)
        env.step = step


def test_a_stop_inside_the_last_game_of_a_frame_budget_is_not_a_whole_test(tmp_path):
    config = preset("cartpole").replace(hidden_units=(8,), seed=0)
    agent, envs, _ = training_parts(config, tmp_path)
    # a budget of 2 frames: the first game runs past it (whole games), and the stop lands there
    stop = StopAfterSteps(envs.env, 3)
    result = evaluation.evaluate(agent, envs.env, envs.pipeline, frames=2, stop=stop)
    envs.close()
    assert result["episodes"] == 0 and result["complete"] is False


@pytest.mark.parametrize("episodes, complete", [(1, True), (2, False)])
def test_a_stop_on_the_last_step_keeps_the_finished_game(tmp_path, episodes, complete):
    config = preset("cartpole").replace(hidden_units=(8,), seed=0)
    agent, envs, _ = training_parts(config, tmp_path)
    stop = StopAtGameOver(envs.env)
    result = evaluation.evaluate(agent, envs.env, envs.pipeline, episodes=episodes,
                               stop=stop)
    envs.close()
    assert stop.requested and result["episodes"] == 1 and result["complete"] is complete


def test_eval_frames_count_resets_and_steps_as_the_thesis_does(tmp_path):
    """figure 5.43: frame_counter += 1 at each reset and at each env step; whole games."""
    config = preset("cartpole").replace(hidden_units=(8,), seed=0, epsilon_test=0.0)
    agent, envs, _ = training_parts(config, tmp_path)
    env, pipeline = envs.env, envs.pipeline
    lengths = evaluation.evaluate(agent, env, pipeline, episodes=3, seed=5)["scores"]
    # CartPole scores 1 a step: the first two games use lengths[0] + lengths[1] + 2 frames
    budget = int(lengths[0] + lengths[1]) + 2
    result = evaluation.evaluate(agent, env, pipeline, frames=budget, seed=5)
    envs.close()
    assert result["scores"] == lengths[:2] and result["complete"]
    assert result["requested_frames"] == budget


def test_the_speed_meter_reads_steady_for_a_steady_run():
    now = [0.0]
    meter = callbacks.SpeedMeter(0, window=60.0, clock=lambda: now[0])
    rates = []
    for end in (3.0, 31.0, 31.5, 33.0, 62.0, 62.2, 95.0, 140.0):  # episodes of any length
        now[0] = end
        rates.append(meter.rate(int(35 * end)))  # 35 steps/s throughout
    assert rates == pytest.approx([35.0] * len(rates), rel=0.05)
    now[0] = 200.0
    rates = [meter.rate(int(35 * 140 + 70 * 60))]  # then 70 steps/s for a minute
    assert rates[0] == pytest.approx(70.0, rel=0.05)


def game_run(tmp_path, **changes):
    """600 random steps of the thesis's Ms. Pac-Man (no learning): the agent's replay."""
    config = preset("thesis").replace(seed=0, epsilon=1.0, epsilon_decay=0.0, memory_size=1000,
                                      learn_start=1000, eval_every=0, plot_every=0,
                                      tensorboard=False, checkpoint_every=10 ** 9, **changes)
    agent, envs, run = training_parts(config, tmp_path)
    try:
        training.train(agent, envs, config, run, steps=600)
    finally:
        envs.close()
    return agent.memory, [float(r["score"]) for r in csv.DictReader(open(tmp_path / "log.csv"))]


def test_life_loss_terminal_and_clipped_rewards_in_the_replay(tmp_path):
    memory, _ = game_run(tmp_path / "a", life_loss_terminal=True, clip_rewards=True)
    stored = memory.rewards[memory.valid]
    assert set(np.unique(stored)) <= {0.0, 1.0} and stored.max() == 1.0  # sign-clipped
    following = np.roll(memory.valid, -1)
    # a lost life ends the target while the game goes on: a terminal whose next slot is played
    assert (memory.terminals & memory.valid & following).any()
    memory, _ = game_run(tmp_path / "b", life_loss_terminal=False, clip_rewards=False)
    assert memory.rewards[memory.valid].max() >= 10  # Ms. Pac-Man's pellets score 10
    assert not (memory.terminals & memory.valid & following).any()


def test_n_step_returns_through_two_lanes_in_the_training_loop(tmp_path):
    gamma = 0.9
    config = preset("cartpole").replace(hidden_units=(8,), seed=0, num_envs=2, n_step=3,
                                        discount_factor=gamma, memory_size=400, learn_start=64,
                                        batch_size=16, tensorboard=False, plot_every=0)
    agent, envs, run = training_parts(config, tmp_path)
    try:
        summary = training.train(agent, envs, config, run, steps=300)
    finally:
        envs.close()
    assert summary["training_count"] > 0
    states, actions, returns, next_states, terminals, discounts = agent.memory.sample(64)
    steps = np.round(np.log(discounts) / np.log(gamma)).astype(int)  # k rewards summed
    assert set(steps) <= {1, 2, 3} and 3 in steps
    # CartPole pays 1 a step: a k-step return is 1 + gamma + ... + gamma^(k-1)
    assert returns == pytest.approx((1 - gamma ** steps) / (1 - gamma), rel=1e-6)
    for lane in agent.memory.lanes:
        assert len(lane) > 0
        idx = lane.sample_indices(4 * lane.capacity)  # nearly every sampleable slot
        lane_returns, next_idx, lane_terminal, lane_discounts = lane.n_step_returns(idx)
        k = np.round(np.log(lane_discounts) / np.log(gamma)).astype(int)
        assert ((next_idx - idx) % lane.capacity == k).all()  # bootstraps k steps ahead
        short = k < 3  # cut short: the episode ended at its k-th step
        last = (idx + k - 1) % lane.capacity
        ended = lane.terminals[last] | ~lane.valid[(last + 1) % lane.capacity]
        assert ended[short].all() and (lane_terminal == lane.terminals[last]).all()
        newest = (lane.cursor - 1) % lane.capacity  # the open game's newest frame
        assert not (short & lane.episode_open & (next_idx == newest)).any()  # not cut by it


def event_scalars(run_dir):
    """{tag: number of values} in the run's TensorBoard event files."""
    import tensorflow as tf
    counts = {}
    for path in (run_dir / "tensorboard").glob("events.out.tfevents.*"):
        for event in tf.compat.v1.train.summary_iterator(str(path)):
            for value in event.summary.value:
                counts[value.tag] = counts.get(value.tag, 0) + 1
    return counts


def test_tensorboard_holds_the_scalars_the_readme_lists(tmp_path):
    result = run_here("--config", "cartpole", "--steps", "600", "--seed", "0", "--run-dir",
                      tmp_path, "--set", "tensorboard=1", "eval_every=300", "eval_episodes=2",
                      "learn_start=100")
    assert result.returncode == 0, result.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    counts = event_scalars(tmp_path)
    for tag in ("train/score", "train/epsilon", "train/avg100"):
        assert counts.get(tag) == len(rows), (tag, counts)
    learned = sum(np.isfinite(float(r["loss"])) for r in rows)  # no loss before learning
    assert 0 < learned < len(rows) and counts.get("train/loss") == learned
    assert counts.get("eval/mean") == 2


def test_a_training_fault_still_writes_every_buffered_scalar(tmp_path):
    """A loss that explodes when learning starts (step 300) ends `train` with a TrainingError;
    the scalars of the episodes before it are in the event file at once, not at exit."""
    from keras_dqn.errors import TrainingError
    config = preset("cartpole").replace(hidden_units=(8,), seed=0, learn_start=300,
                                        learning_rate=1e30, tensorboard=True, plot_every=0)
    agent, envs, run = training_parts(config, tmp_path)
    try:
        with pytest.raises(TrainingError, match="non-finite loss"):
            training.train(agent, envs, config, run, steps=2000)
    finally:
        envs.close()
    episodes = len(list(csv.DictReader(open(tmp_path / "log.csv"))))
    assert episodes > 5 and event_scalars(tmp_path).get("train/score") == episodes
    assert run.log_file.closed


class Recorder(callbacks.Callback):
    """Every event the loop sends, with the step and episode counts it sees."""

    def __init__(self):
        self.events = []

    def on_start(self, loop):
        self.events.append(("start", loop.agent.step_count))

    def on_step(self, loop):
        self.events.append(("step", loop.agent.step_count))

    def on_episode_end(self, loop, game):
        self.events.append(("episode", loop.run.episode, game.steps, game.score))

    def between_steps(self, loop):
        self.events.append(("between", loop.agent.step_count))

    def on_end(self, loop):
        self.events.append(("end", loop.agent.step_count))
        return {"recorded": len(self.events)}


def test_the_loop_calls_its_callbacks_in_the_thesis_order(tmp_path):
    """Driven directly on real CartPole: a start, one step event per env step followed by the
    moment between steps, an episode end after its last step (its length and score those of
    the game just played), an end whose dict joins the summary."""
    config = preset("cartpole").replace(hidden_units=(8,), seed=0, learn_start=32,
                                        batch_size=8, tensorboard=False, plot_every=0)
    agent, envs, run = training_parts(config, tmp_path)
    recorder = Recorder()
    try:
        summary = training.train(agent, envs, config, run, steps=200,
                                 callbacks=[callbacks.Checkpoints(), recorder])
    finally:
        envs.close()
    kinds = [event[0] for event in recorder.events]
    assert kinds[0] == "start" and kinds[-1] == "end" and kinds.count("step") == 200
    steps = [event[1] for event in recorder.events if event[0] == "step"]
    assert steps == list(range(1, 201))
    games = [event for event in recorder.events if event[0] == "episode"]
    assert games and [g[1] for g in games] == list(range(1, len(games) + 1))
    assert sum(g[2] for g in games) <= 200 and all(g[3] == g[2] for g in games)  # 1 a step
    for i, kind in enumerate(kinds[1:-1], 1):  # a step, then its game's end if it ended
        if kind == "step":  # there, then the moment between steps
            assert kinds[i + 1] in ("between", "episode")
        if kind == "episode":
            assert kinds[i - 1] == "step" and kinds[i + 1] == "between"
    assert summary["recorded"] == len(recorder.events) and summary["steps"] == 200
    assert summary["checkpoint"] == str(tmp_path / "checkpoint.h5")
    assert summary["training_count"] == agent.training_count > 0
