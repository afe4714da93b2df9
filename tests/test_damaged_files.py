"""Issue 38, cases 5-7: a damaged or edited checkpoint or replay is one line, never a
traceback, and never half-used. 'Re-signed' files are edited and then given a valid
checksum, as a determined editor would: the values themselves must still be refused."""
import json

import h5py
import numpy as np
import pytest

from keras_dqn import checkpoint
from keras_dqn.errors import UserError
from tests.conftest import make_agent, run_here, trained_agent


def resign(path, edit):
    """Apply `edit(handle)` to the checkpoint and give it a valid checksum again."""
    with h5py.File(path, "a") as handle:
        edit(handle)
        handle[checkpoint.GROUP].attrs["crc32"] = checkpoint._checksum(handle)


def edit_json(handle, attribute, change):
    group = handle[checkpoint.GROUP]
    group.attrs[attribute] = json.dumps({**json.loads(group.attrs[attribute]), **change})


@pytest.fixture
def saved(tmp_path, tiny_config):
    agent = trained_agent(tiny_config)
    return checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 4}, with_replay=True)


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the frames array
    path.write_bytes(bytes(data))


def rezip_with_an_action_out_of_range(path):
    with np.load(path, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    arrays["actions"] = arrays["actions"] + 100
    np.savez(path, **arrays)


@pytest.mark.parametrize("damage", [truncate, flip_a_byte, lambda p: p.write_bytes(b""),
                                    rezip_with_an_action_out_of_range],
                         ids=["truncated", "flipped", "empty", "edited"])
def test_a_damaged_replay_is_a_line_and_an_empty_memory(saved, tiny_config, damage):
    damage(checkpoint.replay_path(saved))
    meta, _ = checkpoint.inspect(saved)
    fresh = make_agent(tiny_config)
    note = checkpoint.restore(saved, fresh, meta)
    assert note.endswith("replay memory starts empty") and len(fresh.memory) == 0
    assert not fresh.memory.valid.any() and fresh.step_count == meta["step_count"]
    if damage is rezip_with_an_action_out_of_range:  # a valid zip: only the replay's own CRC
        assert "(checksum mismatch: damaged or edited)" in note, note


def test_a_resume_with_a_damaged_replay_goes_on_with_an_empty_memory(tmp_path):
    run = tmp_path / "run"
    assert run_here("--config", "cartpole", "--steps", "300", "--run-dir", run,
                    "--set", "learn_start=100", "tensorboard=0").returncode == 0
    truncate(run / "checkpoint.replay.npz")
    out = run_here("--load", run / "checkpoint.h5", "--steps", "50", "--set", "tensorboard=0")
    assert out.returncode == 0, out.stderr[-800:]
    assert "checkpoint.replay.npz not used (damaged: " in out.stdout


@pytest.mark.parametrize("change, words", [
    ({"env_id": 5}, "env_id=5: expected str"),
    ({"batch_size": 1.5}, "batch_size=1.5: expected int"),
    ({"memory_size": 1e6}, "memory_size=1000000.0: expected int"),
    ({"double_dqn": "no"}, "double_dqn='no': expected bool"),
    ({"hidden_units": [8, "8"]}, "hidden_units=(8, '8'): expected tuple"),
    ({"learning_rate": -1}, "learning_rate=-1: must be greater than 0"),
])
def test_stored_settings_are_checked_as_set_values_are(saved, change, words):
    resign(saved, lambda handle: edit_json(handle, "settings", change))
    with pytest.raises(UserError, match="its stored settings are refused: ") as refused:
        checkpoint.inspect(saved)
    assert words in str(refused.value)


@pytest.mark.parametrize("change", [{"step_count": -100}, {"step_count": "100"},
                                    {"training_count": 2.5}, {"epsilon": 3.0},
                                    {"episode": True}, {"input_dimension": [0]},
                                    {"total_action": 0}, {"wall_time": float("nan")}])
def test_stored_counters_are_checked(saved, change):
    resign(saved, lambda handle: edit_json(handle, "meta", change))
    name = next(iter(change))
    with pytest.raises(UserError, match=f"its {name} is .*the file was edited"):
        checkpoint.inspect(saved)


def test_a_resume_from_a_negative_step_count_changes_nothing(tmp_path):
    run = tmp_path / "run"
    assert run_here("--config", "cartpole", "--steps", "300", "--run-dir", run,
                    "--set", "tensorboard=0").returncode == 0
    resign(run / "checkpoint.h5", lambda handle: edit_json(handle, "meta", {"step_count": -100}))
    before = {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()}
    out = run_here("--load", run / "checkpoint.h5", "--steps", "50")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "its step_count is -100" in out.stderr
    assert {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()} == before


def rename_the_layer_classes(handle):
    config = json.loads(handle.attrs["model_config"])
    for layer in config["config"]["layers"]:
        if layer["class_name"] == "Dense":
            layer["class_name"] = "NoSuchDense"
    handle.attrs["model_config"] = json.dumps(config)


def test_an_unknown_layer_class_is_one_line(saved, tiny_config):
    resign(saved, rename_the_layer_classes)
    meta, _ = checkpoint.inspect(saved)
    with pytest.raises(UserError, match="its network cannot be rebuilt by Keras .*NoSuchDense"):
        checkpoint.restore(saved, make_agent(tiny_config), meta)


@pytest.mark.parametrize("config", ["{}", '{"class_name": "Functional", "config": {}}'])
def test_an_empty_model_configuration_is_refused(saved, config):
    resign(saved, lambda handle: handle.attrs.__setitem__("model_config", config))
    with pytest.raises(UserError, match="its network has no layers"):
        checkpoint.inspect(saved)


def test_a_missing_group_is_one_line(saved, tiny_config):
    resign(saved, lambda handle: handle[checkpoint.GROUP].__delitem__("target_weights"))
    meta, _ = checkpoint.inspect(saved)
    with pytest.raises(UserError, match=r"damaged checkpoint \(KeyError\)"):
        checkpoint.restore(saved, make_agent(tiny_config), meta)


def test_bytes_flipped_anywhere_are_refused_in_one_line_or_load(saved, tiny_config):
    """h5py reports damage in its own structures as OSError, RuntimeError, KeyError, ...:
    whichever byte flips, inspect and restore either work or raise a UserError."""
    original = saved.read_bytes()
    rng = np.random.default_rng(0)
    outcomes = set()
    for offset in rng.choice(len(original), size=40, replace=False):
        data = bytearray(original)
        data[offset] ^= 0xFF
        saved.write_bytes(bytes(data))
        try:
            meta, _ = checkpoint.inspect(saved)
            checkpoint.restore(saved, make_agent(tiny_config), meta, with_replay=False)
            outcomes.add("loaded")
        except UserError:
            outcomes.add("refused")
    assert "refused" in outcomes


def test_a_checkpoint_saved_over_while_it_is_read_is_refused(saved, tiny_config):
    meta, _ = checkpoint.inspect(saved)
    checkpoint.save(saved, trained_agent(tiny_config, steps=20), {"episode": 9},
                    episode=({"score": 1.0}, {"state": np.zeros(4)}))
    with pytest.raises(UserError, match="was saved over while this run read it"):
        checkpoint.restore(saved, make_agent(tiny_config), meta)
    with pytest.raises(UserError, match="was saved over while this run read it"):
        checkpoint.read_episode(saved, meta)


@pytest.mark.parametrize("row", ["7,abc,20,21.0,0.5,0.1,3,21.0,1.0", "7,140,20,x,0.5,0.1,3,21.0,1.0"],
                         ids=["steps", "score"])
def test_a_resume_with_text_in_a_number_of_the_log_changes_nothing(tmp_path, row):
    run = tmp_path / "run"
    assert run_here("--config", "cartpole", "--steps", "300", "--run-dir", run,
                    "--set", "tensorboard=0").returncode == 0
    with open(run / "log.csv", "a") as log:
        log.write(row + "\n")
    before = {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()}
    out = run_here("--load", run / "checkpoint.h5", "--steps", "50")
    assert out.returncode == 2, out.stderr[-2000:]
    name = "steps" if row.split(",")[1] == "abc" else "score"
    assert out.stderr.strip().splitlines() == [
        f"error: {run / 'log.csv'}: episode 7 has {name}={row.split(',')[1 if name == 'steps' else 3]!r}, "
        f"not a number; mend or delete that row to resume"]
    assert {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()} == before


def resign_replay(checkpoint_path, edit):
    """Apply `edit(arrays)` to the replay file and re-sign it: its save id kept, the CRC32
    the checkpoint records for it recomputed."""
    replay = checkpoint.replay_path(checkpoint_path)
    with np.load(replay, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    edit(arrays)
    np.savez(replay, **arrays)
    crc = checkpoint._replay_checksum({k: v for k, v in arrays.items() if k != "save_id"})
    resign(checkpoint_path, lambda handle: edit_json(handle, "meta", {"replay_crc32": crc}))


def meta_at(index, value):
    def edit(arrays):
        arrays["meta"] = arrays["meta"].copy()
        arrays["meta"][index] = value
    return edit


@pytest.mark.parametrize("edit, why", [
    (lambda a: a.__setitem__("actions", a["actions"] + 2), "it holds actions outside 0..1"),
    (lambda a: a.__setitem__("actions", a["actions"] - 5), "it holds actions outside 0..1"),
    (meta_at(3, 10 ** 6), "its count 1000000 or cursor"),
    (meta_at(2, -1), "or cursor -1 is out of range"),
    (lambda a: a.__setitem__("rewards", a["rewards"] * np.nan), "a reward that is not a finite"),
    (lambda a: a.__setitem__("valid", a["valid"][:3]), "saved replay valid are (3,) bool"),
], ids=["action-high", "action-negative", "count", "cursor", "reward-nan", "short-array"])
def test_a_resigned_replay_with_values_out_of_range_is_not_used(saved, tiny_config, edit, why):
    resign_replay(saved, edit)
    meta, _ = checkpoint.inspect(saved)
    fresh = make_agent(tiny_config)
    note = checkpoint.restore(saved, fresh, meta)
    assert why in note and note.endswith("replay memory starts empty"), note
    assert len(fresh.memory) == 0 and not fresh.memory.valid.any()


def test_a_bad_lane_leaves_every_lane_empty(tmp_path):
    """A two-lane memory whose second lane is out of range: the first is not loaded either."""
    from keras_dqn.replay_memory import MultiLaneMemory
    rng = np.random.default_rng(0)
    memory = MultiLaneMemory(20, (4,), np.float32, 1, rng, lanes=2)
    for lane in memory.lanes:
        lane.start_episode(np.zeros(4, np.float32))
        for i in range(5):
            lane.add(i % 2, 1.0, np.full(4, i, np.float32), False)
    arrays = memory.state_dict()
    arrays["lane1_actions"] = arrays["lane1_actions"] + 7
    fresh = MultiLaneMemory(20, (4,), np.float32, 1, rng, lanes=2)
    with pytest.raises(ValueError, match="actions outside 0..1"):
        fresh.load_state_dict(arrays, actions=2)
    assert len(fresh) == 0 and not fresh.lanes[0].valid.any()


def test_a_resume_with_a_log_of_other_columns_changes_nothing(tmp_path):
    run = tmp_path / "run"
    assert run_here("--config", "cartpole", "--steps", "300", "--run-dir", run,
                    "--set", "tensorboard=0").returncode == 0
    lines = (run / "log.csv").read_text().splitlines(keepends=True)
    (run / "log.csv").write_text(lines[0].replace("score", "points") + "".join(lines[1:]))
    before = {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()}
    out = run_here("--load", run / "checkpoint.h5", "--steps", "50")
    assert out.returncode == 2 and out.stderr.strip().splitlines() == [
        f"error: {run / 'log.csv'}: no column score; it is not this tool's log: move it away "
        f"to resume"], out.stderr
    assert {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()} == before


def drop(name):
    return lambda arrays: arrays.pop(name)


@pytest.mark.parametrize("edit", [drop("frames"), meta_at(2, np.iinfo(np.int64).max)],
                         ids=["array-missing", "huge-cursor"])
def test_a_replay_without_a_checksum_edited_by_hand_is_not_used(saved, tiny_config, edit):
    """A replay of a checkpoint from before the replay's CRC32 (no replay_crc32), edited."""
    replay = checkpoint.replay_path(saved)
    with np.load(replay, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    edit(arrays)
    np.savez(replay, **arrays)
    def without_crc(handle):
        group = handle[checkpoint.GROUP]
        meta = json.loads(group.attrs["meta"])
        del meta["replay_crc32"]
        group.attrs["meta"] = json.dumps(meta)
    resign(saved, without_crc)
    meta, _ = checkpoint.inspect(saved)
    fresh = make_agent(tiny_config)
    note = checkpoint.restore(saved, fresh, meta)
    assert note.endswith("replay memory starts empty") and len(fresh.memory) == 0, note
