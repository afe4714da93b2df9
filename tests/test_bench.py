"""What the benches hand to Stable-Baselines3: the peer must receive the settings the README
says it runs with, read from our presets, not copied."""
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "bench"))
import bench_atari  # noqa: E402
import bench_classic  # noqa: E402

# rl-baselines3-zoo's hyperparams/dqn.yml, the blocks of the envs our *_zoo presets run, as
# the file has them (github.com/DLR-RM/rl-baselines3-zoo at 22e3ff2, where the file last
# changed in eec15dc, 2026-04-01). Copied, not retyped: the tests read the values from this
# text as the zoo does, by the preset's env id.
ZOO_DQN_YML = """\
# Almost Tuned
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 10
  train_freq: 256
  gradient_steps: 128
  exploration_fraction: 0.16
  exploration_final_eps: 0.04
  policy_kwargs: "dict(net_arch=[256, 256])"

# Tuned
MountainCar-v0:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  learning_rate: !!float 4e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  target_update_interval: 600
  train_freq: 16
  gradient_steps: 8
  exploration_fraction: 0.2
  exploration_final_eps: 0.07
  policy_kwargs: "dict(net_arch=[256, 256])"

# Tuned
LunarLander-v3:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 250
  train_freq: 4
  gradient_steps: -1
  exploration_fraction: 0.12
  exploration_final_eps: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

# Tuned
Acrobot-v1:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 250
  train_freq: 4
  gradient_steps: -1
  exploration_fraction: 0.12
  exploration_final_eps: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"
"""


def zoo_blocks(text):
    """The env blocks of a zoo hyperparameter file as the zoo's YAML loader reads these
    lines: `!!float` numbers as floats, other numbers as ints or floats, quoted strings
    unquoted (a small reader: PyYAML is no dependency of this project)."""
    blocks, block = {}, None
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, _, value = line.strip().partition(":")
        value = value.strip()
        if not line.startswith(" "):
            block = blocks[key] = {}
        elif value.startswith("!!float"):
            block[key] = float(value.split()[1])
        elif value[:1] in "'\"":
            block[key] = value[1:-1]
        else:
            block[key] = float(value) if any(c in value for c in ".e") else int(value)
    return blocks


ZOO = zoo_blocks(ZOO_DQN_YML)
ZOO_PRESETS = ["acrobot_zoo", "cartpole_zoo", "lunar_lander_zoo", "mountain_car_zoo"]


def test_the_zoo_text_holds_every_zoo_preset_s_env():
    from keras_dqn.presets import PRESETS
    zoo_presets = sorted(name for name in PRESETS if name.endswith("_zoo"))
    assert zoo_presets == ZOO_PRESETS  # a new one needs its block above
    assert sorted(PRESETS[name].env_id for name in zoo_presets) == sorted(ZOO)
    assert len(ZOO["Acrobot-v1"]) == 13 and ZOO["CartPole-v1"]["n_timesteps"] == 50_000.0


@pytest.mark.parametrize("name", ZOO_PRESETS)
def test_sb3_receives_the_zoo_block(name):
    """What bench_classic hands SB3 for the preset is the zoo's block for the preset's env,
    key by key, and the preset's network is the block's net_arch."""
    import re

    from keras_dqn.presets import PRESETS
    config = PRESETS[name]
    zoo = ZOO[config.env_id]
    block = bench_classic.zoo_block(name)
    assert sorted(block) == sorted(set(zoo) - {"policy", "policy_kwargs"})
    assert block == pytest.approx({key: zoo[key] for key in block})
    assert zoo["policy"] == "MlpPolicy" and config.network == "mlp"
    net_arch = re.fullmatch(r"dict\(net_arch=\[([\d, ]+)\]\)", zoo["policy_kwargs"])[1]
    assert config.hidden_units == tuple(int(units) for units in net_arch.split(","))


def test_sb3_receives_the_thesis_settings_on_ms_pacman():
    settings = bench_atari.sb3_settings()
    assert {k: settings[k] for k in ("learning_rate", "buffer_size", "learning_starts",
                                     "batch_size", "gamma", "train_freq", "gradient_steps",
                                     "target_update_interval")} == {
        "learning_rate": 0.00025, "buffer_size": 1024, "learning_starts": 200, "batch_size": 32,
        "gamma": 0.99, "train_freq": 4, "gradient_steps": 1,
        "target_update_interval": 2000}  # 500 training steps of one per 4 env steps
    assert settings["max_grad_norm"] >= 1e30  # the thesis clips no gradient
    assert settings["policy_kwargs"]["optimizer_class"] == "RMSprop"
    assert settings["policy_kwargs"]["optimizer_kwargs"] == {"alpha": 0.9, "eps": 1e-7}
    assert (settings["clip_rewards"], settings["frame_stack"], settings["frame_size"]) == (
        True, 4, 84)
    assert settings["exploration_initial_eps"] == settings["exploration_final_eps"] == 0.1
    every_step = bench_atari.sb3_settings(train_every=1)  # the Atari-100k regime, both sides
    assert (every_step["train_freq"], every_step["gradient_steps"],
            every_step["target_update_interval"]) == (1, 1, 500)


def test_the_car_racing_loop_runs_the_presets_own_memory(tmp_path):
    import bench_car_racing
    command = bench_car_racing.loop_command(2, 100, 0, tmp_path)
    assert not any(part.startswith("memory_size=") for part in command)
    assert command[command.index("--config") + 1] == "car_racing"
    assert "memory_size=20000" in bench_car_racing.loop_command(2, 100, 0, tmp_path, 20000)


def test_the_car_racing_baselines_explore_as_the_preset_does():
    import numpy as np

    import bench_car_racing
    from keras_dqn.car_racing.car_dqn import gas_weights
    from keras_dqn.car_racing.settings import PRESET
    actions = bench_car_racing.preset_actions(30_000)
    frequencies = np.bincount(actions, minlength=5) / len(actions)
    assert frequencies == pytest.approx(gas_weights(PRESET, 5), abs=0.01)
    assert frequencies[1] > 0.7  # the gas action, 15 times as likely as each other


def test_step_cost_times_acting_greedily(tmp_path):
    """bench_step_cost's act figure: a forward pass on every step, whatever the agent's
    epsilon was."""
    import bench_step_cost
    from keras_dqn.presets import preset
    from tests.conftest import training_parts
    config = preset("cartpole").replace(hidden_units=(8,), seed=0)
    agent, envs, _ = training_parts(config, tmp_path)
    agent.epsilon = 1.0
    calls = []
    forward = agent.networks.predict
    agent.networks.predict = lambda state: calls.append(1) or forward(state)
    envs.pipeline.reset(envs.env.reset(seed=0)[0])
    bench_step_cost.act_seconds((agent, envs.env, envs.pipeline), times=40)
    envs.close()
    assert len(calls) == 40


def test_the_replay_bench_times_both_memories_on_the_presets_cycle():
    import bench_replay
    result = bench_replay.bench("cartpole", rounds=1, calls=2, memory_size=3000)
    assert result["replay_bytes"]["prioritized"] - result["replay_bytes"]["uniform"] == \
        result["tree_bytes"] == 16 << (result["memory_size"] - 1).bit_length()
    assert (result["train_every"], result["gradient_steps"]) == (1, 1)  # the preset's cycle
    assert all(result[f"{replay}_{part}_ms"] > 0 for replay in ("uniform", "prioritized")
               for part in ("cycle", "draw"))


def test_the_lap_record_reads_tiles_and_frames_where_the_episode_ends(capsys):
    import car_racing_laps
    from keras_dqn.car_racing.car_dqn import SELECTED_ACTIONS, make_car_env
    from keras_dqn.car_racing.settings import PRESET
    env, _ = make_car_env(PRESET, for_eval=True)
    env = car_racing_laps.LapRecord(env, trace=[1], table=SELECTED_ACTIONS)
    env.reset(seed=0)
    done = False
    while not done:  # full gas straight on: off the road at the first bend, to the cap
        _, _, terminated, truncated, _ = env.step(1)
        done = terminated or truncated
    car = env.unwrapped
    env.close()
    assert env.laps == [(car.tile_visited_count, len(car.track), 1000, 0, False)]
    assert 2 < car.tile_visited_count < 0.9 * len(car.track)
    assert car_racing_laps.lap_class(car.tile_visited_count, len(car.track)) == "off"
    lines = capsys.readouterr().out.splitlines()
    agent_steps = -(-1000 // PRESET.action_repeat)
    assert len(lines) == agent_steps // 40
    assert lines[0].startswith("episode 1 step 40: action (0.0, 1.0, 0.0), ")
    assert all(f"of {len(car.track)}, skipped 0," in line for line in lines)


def test_an_early_stop_in_the_test_is_not_a_playfield_exit():
    import car_racing_laps
    from keras_dqn.car_racing.car_dqn import make_car_env
    from keras_dqn.car_racing.settings import PRESET
    config = PRESET.replace(early_stop_in_eval=True)
    env, _ = make_car_env(config, for_eval=True)
    env = car_racing_laps.LapRecord(env)
    env.reset(seed=0)
    done = False
    while not done:  # standing still: -0.1 a frame, stopped after the grace and 8 more steps
        _, _, terminated, truncated, info = env.step(3)
        done = terminated or truncated
    env.close()
    steps = config.early_stop_grace + config.max_negative_rewards
    assert terminated and info["early_stop"]
    assert env.laps == [(2, len(env.unwrapped.track), steps * config.action_repeat, 0, False)]


def test_lap_classes_and_skipped_tiles():
    import numpy as np

    import car_racing_laps
    assert car_racing_laps.skipped_tiles([0, 1, 2, 5, 6]) == 2
    assert car_racing_laps.skipped_tiles([0, 1, 2]) == 0
    assert [car_racing_laps.lap_class(v, 300) for v in (300, 299, 270, 269)] == [
        "lap", "near", "near", "off"]
    laps = [(300, 300, 800, 0, False), (290, 300, 1000, 10, False), (295, 300, 700, 5, True),
            (10, 300, 1000, 0, False)]
    summary = car_racing_laps.class_summary(np.array([920.0, 866.7, 783.3, -66.7]), laps)
    assert summary["lap"]["episodes"] == 1 and summary["lap"]["frames"] == 800
    assert summary["near"] == pytest.approx({
        "episodes": 2, "mean": 825.0, "std": 41.7, "min": 783.3, "max": 866.7,
        "tiles": (290 / 300 + 295 / 300) / 2, "frames": 850, "skipped": 7.5, "out": 1})
    assert summary["off"]["out"] == 0 and summary["off"]["tiles"] == pytest.approx(10 / 300)
