"""Settings: one source of truth (each field's default, meaning and limits in its own setting call),
None where a setting is not set, the thesis's constructors reading their defaults from it, and
version 0.1's checkpoints read as this version writes them."""
import inspect
import json
from dataclasses import fields

import pytest

from keras_dqn import checkpoint
from keras_dqn import legacy, overrides, presets
from keras_dqn.car_racing.settings import PRESET as CAR, CarConfig
from keras_dqn.config import Config
from keras_dqn.overrides import apply_overrides
from keras_dqn.presets import preset
from keras_dqn.errors import UserError
from tests.conftest import make_agent, trained_agent

UNSET = ("seed", "crop_top", "crop_bottom", "eval_episodes", "max_steps", "lr_decay_steps")


def test_every_setting_says_what_it_is_and_its_kind():
    for cls in (Config, CarConfig):
        for item in fields(cls):
            assert item.metadata["what"] and item.metadata["kind"] in (str, int, float, bool, tuple)


def test_unset_settings_are_none_not_sentinels():
    thesis = Config()
    assert all(getattr(thesis, name) is None for name in UNSET)
    assert preset("lunar_lander_zoo").gradient_steps is None  # the zoo's -1
    assert preset("lunar_lander_zoo").gradient_steps_each == 4  # as many as train_every
    changed = apply_overrides(thesis.replace(seed=3), ["seed=none", "crop_top=10", "max_steps=5"])
    assert changed.seed is None and changed.crop_top == 10 and changed.max_steps == 5


@pytest.mark.parametrize("assignment, fragment", [
    ("seed=7", None),
    ("seed=-1", "must be at least 0, or none"),  # version 0.1's "draw one" is none now
    ("seed=4294967296", "must be at most 4294967295, or none"),  # NumPy's seed range
    ("gradient_steps=-1", "must be greater than 0, or none"),
    ("eval_episodes=0", "must be greater than 0, or none"),
    ("crop_top=-1", "must be at least 0, or none"),
    ("max_steps=0", "must be greater than 0, or none"),
    ("learning_rate=none", "expected float"),
    ("batch_size=none", "expected int"),
    ("optimizer=sgd", "choose one of rmsprop, adam"),
    ("discount_factor=1.5", "must be at most 1"),
    ("epsilon_test=-0.1", "must be at least 0"),
    ("rmsprop_rho=2", "rmsprop_rho=2.0: must be below 1"),
    ("rmsprop_rho=0", "rmsprop_rho=0.0: must be greater than 0"),
    ("rmsprop_centered=maybe", "expected bool"),
])
def test_each_limit_is_the_one_written_beside_its_field(assignment, fragment):
    if fragment is None:
        assert apply_overrides(Config(), [assignment]).seed == 7
        return
    with pytest.raises(UserError, match=fragment):
        apply_overrides(Config(), [assignment])


def test_a_report_setting_has_its_limits_and_the_core_does_not_know_it():
    with pytest.raises(UserError, match="gas_weight=0.5: must be at least 1"):
        apply_overrides(CAR, ["gas_weight=0.5"])
    with pytest.raises(UserError, match="dropout=1.0: must be below 1"):
        apply_overrides(CAR, ["dropout=1"])
    with pytest.raises(UserError, match="unknown setting"):
        apply_overrides(Config(), ["gas_weight=2"])
    with pytest.raises(UserError, match="network=car_cnn: choose one of thesis_cnn, mlp"):
        apply_overrides(Config(), ["network=car_cnn"])


def test_the_settings_a_checkpoint_fixes_are_marked_on_their_fields():
    core = {"network", "hidden_units", "dueling", "optimizer", "normalize_inputs",
            "frame_stack", "frame_size", "crop_top", "crop_bottom", "frame_pool",
            "conv_padding", "rmsprop_centered"}
    assert set(Config.fixed_on_load()) == core
    assert set(CarConfig.fixed_on_load()) == core | {"dropout", "car_actions", "mask"}


def test_the_nature_preset_is_the_papers_table():
    """Mnih et al. 2015, Extended Data Table 1, as DeepMind's code counts it: steps are agent
    steps (4 frames each), the target synced every 10,000 of them (2,500 updates)."""
    nature, thesis = preset("nature"), preset("thesis")
    assert (nature.batch_size, nature.memory_size, nature.frame_stack) == (32, 1_000_000, 4)
    assert nature.target_update_every * nature.train_every == 10_000
    assert (nature.discount_factor, nature.train_every, nature.learning_rate) == (0.99, 4, 0.00025)
    assert (nature.optimizer, nature.rmsprop_rho, nature.rmsprop_centered) == (
        "rmsprop", 0.95, True)
    assert nature.optimizer_epsilon == 0.01 / 32 ** 2  # the paper's 0.01 on a summed gradient
    assert (nature.epsilon, nature.epsilon_min, nature.learn_start) == (1.0, 0.1, 50_000)
    assert nature.epsilon - nature.epsilon_decay * 1_000_000 == pytest.approx(0.1)
    assert (nature.loss, nature.clip_rewards, nature.frame_pool) == ("huber", True, 2)
    assert (nature.crop_top, nature.crop_bottom, nature.max_steps) == (0, 210, 12_500_000)
    assert (thesis.rmsprop_rho, thesis.rmsprop_centered, thesis.frame_pool) == (0.9, False, 1)


def test_the_thesis_constructors_read_their_defaults_from_the_config(tiny_config):
    from keras_dqn.agent import Agent
    from keras_dqn.network import DeepQNetwork
    for cls in (Agent, DeepQNetwork):
        defaults = {name: p.default for name, p in inspect.signature(cls).parameters.items()}
        for name in ("learning_rate", "batch_size", "discount_factor", "input_dimension"):
            assert defaults[name] is None, (cls.__name__, name)
    agent = make_agent(tiny_config.replace(learning_rate=0.0042, batch_size=16))
    assert agent.config.learning_rate == agent.networks.config.learning_rate == 0.0042
    assert float(agent.networks.optimizer.learning_rate) == pytest.approx(0.0042)
    given = Agent(2, learning_rate=0.5, input_dimension=(4,), config=tiny_config)
    assert given.config.learning_rate == 0.5 and given.config.batch_size == tiny_config.batch_size
    thesis = Agent(9, config=Config(seed=0))
    assert thesis.input_dimension == (4, 84, 84)  # INPUT_DIMS from frame_stack and frame_size


CAR_FIELDS = {"car_actions": 5, "gas_weight": 15.0, "exploration": "uniform", "best_by": "eval",
              "dropout": 0.0, "max_negative_rewards": 0, "early_stop_grace": 0,
              "early_stop_terminal": True, "early_stop_in_eval": False,
              "reward_increment": 0.0, "reward_increment_on": "positive"}


def legacy_text(base, **changes):
    """`base` as version 0.1 wrote its settings: every report's fields in one flat dict, -1 or
    0 where a setting was unset, no report name."""
    data = json.loads(base.to_json())
    data.pop("report")
    for name, unset in legacy._LEGACY_UNSET.items():
        if data[name] is None:
            data[name] = unset
    return json.dumps({"env_adapter": "gym", **CAR_FIELDS, **data, **changes})


def upgrade(text):
    return legacy.upgrade_settings(text)


def test_version_0_1_settings_are_read_with_none_for_unset():
    upgraded = json.loads(upgrade(legacy_text(Config())))
    assert upgraded["report"] == "core" and "env_adapter" not in upgraded
    read = Config.from_json(upgrade(legacy_text(
        Config(), seed=7, gradient_steps=-1, eval_episodes=0, max_steps=0, crop_top=-1)))
    assert (read.seed, read.gradient_steps, read.eval_episodes, read.max_steps,
            read.crop_top) == (7, None, None, None, None)
    car = json.loads(upgrade(legacy_text(
        CAR, env_adapter="car_racing", eval_frames=0)))
    assert car["report"] == "car_racing" and car["eval_frames"] is None
    assert CarConfig.from_json(json.dumps(car)).exploration == "gas"
    with pytest.raises(UserError, match="reward_increment is the car_racing report's now"):
        upgrade(legacy_text(Config(), reward_increment=0.5))


def test_a_version_0_1_checkpoint_loads_and_resumes(tmp_path, tiny_config):
    import h5py
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 3}, with_replay=True)
    with h5py.File(path, "a") as handle:  # as version 0.1 wrote it: format 2, flat settings
        group = handle[checkpoint.GROUP]
        group.attrs["meta"] = json.dumps({**json.loads(group.attrs["meta"]), "format": 2})
        group.attrs["settings"] = legacy_text(tiny_config, seed=0)
        group.attrs["crc32"] = checkpoint._checksum(handle)
    meta, settings = checkpoint.inspect(path)  # no plug-in needed for a core checkpoint
    assert settings == tiny_config
    assert "restored: 40 transitions" in checkpoint.restore(path, make_agent(tiny_config), meta)


def test_a_report_checkpoint_needs_its_report(tmp_path, tiny_config):
    import h5py
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 3})
    with h5py.File(path, "a") as handle:
        group = handle[checkpoint.GROUP]
        data = json.loads(group.attrs["settings"])
        group.attrs["settings"] = json.dumps({**data, "report": "car_racing"})
        group.attrs["crc32"] = checkpoint._checksum(handle)
    with pytest.raises(UserError, match="report 'car_racing', which this command does not know"):
        checkpoint.inspect(path)

    def broken_package():
        raise ImportError("No module named 'car_racing'")
    with pytest.raises(UserError, match="report's package cannot be imported .*car_racing"):
        checkpoint.inspect(path, {"car_racing": broken_package})


@pytest.mark.parametrize("name", [*presets.PRESETS, "car_racing", "car_racing_fast"])
def test_show_lists_every_setting_with_a_value_that_set_reads_back_as_it_is(name):
    from keras_dqn.car_racing.settings import PRESETS as CAR_PRESETS
    config = CAR_PRESETS[name] if name in CAR_PRESETS else preset(name)
    lines = overrides.show(config, name).splitlines()
    assert len(lines) == 1 + len(fields(config))
    for item, line in zip(fields(config), lines[1:]):
        changed, shown_name, value = line[0], *line[2:].split()[:2]
        assert shown_name == item.name and item.metadata["what"] in line
        assert (changed == "*") == (getattr(config, item.name) != getattr(type(config)(), item.name))
        assert apply_overrides(config, [f"{item.name}={value}"]) == config, (item.name, value)


def test_a_misspelt_setting_suggests_the_closest_names():
    with pytest.raises(UserError, match=r"--set lerning_rate: unknown setting; did you mean "
                                        r"learning_rate\?"):
        apply_overrides(Config(), ["lerning_rate=1"])
    with pytest.raises(UserError, match=r"--set zzzz: unknown setting \(`--config "
                                        r"PRESET --show` lists every setting\)"):
        apply_overrides(Config(), ["zzzz=1"])


def test_the_fields_version_0_1_wrote_for_the_car_report_are_its_own_now():
    """legacy.py drops them from a core checkpoint of 0.1 only because the car report has
    them now: each is a CarConfig setting the core's Config lacks."""
    car_only = {f.name for f in fields(CarConfig)} - {f.name for f in fields(Config)}
    assert set(legacy._VERSION_0_1_CAR_FIELDS) <= car_only
    assert legacy._VERSION_0_1_CAR_FIELDS == CAR_FIELDS
