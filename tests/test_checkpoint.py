import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

import checkpoint
from agent import Agent
from config import VERSION
from errors import UserError


def make_agent(config):
    return Agent(2, learning_rate=config.learning_rate, input_dimension=(4,),
                 batch_size=config.batch_size, discount_factor=config.discount_factor,
                 memory_size=config.memory_size, epsilon=config.epsilon,
                 epsilon_decay=config.epsilon_decay, config=config, frame_dtype=np.float32,
                 seed=config.seed)


def trained_agent(config, steps=40):
    agent = make_agent(config)
    rng = np.random.default_rng(0)
    state = rng.standard_normal(4).astype(np.float32)
    for i in range(steps):
        nxt = rng.standard_normal(4).astype(np.float32)
        agent.store_transition(state, i % 2, 1.0, nxt, i % 10 == 9)
        agent.update_epsilon()
        if agent.ready_to_learn():
            agent.learn()
        state = nxt
    return agent


def test_round_trip_restores_everything(tmp_path, tiny_config):
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 4}, with_replay=True)
    meta, settings = checkpoint.inspect(path)
    assert settings == tiny_config and meta["episode"] == 4
    fresh = make_agent(tiny_config)
    note = checkpoint.restore(path, fresh, meta)
    assert "restored" in note
    states = np.random.default_rng(1).standard_normal((5, 4)).astype(np.float32)
    assert np.array_equal(fresh.networks.predict(states), agent.networks.predict(states))
    for a, b in zip(fresh.networks.target_model.get_weights(),
                    agent.networks.target_model.get_weights()):
        assert np.array_equal(a, b)
    for a, b in zip(fresh.networks.optimizer.variables, agent.networks.optimizer.variables):
        assert np.array_equal(a.numpy(), b.numpy())
    assert (fresh.step_count, fresh.training_count) == (agent.step_count, agent.training_count)
    assert fresh.epsilon == agent.epsilon < 1.0
    assert fresh.rng.random() == agent.rng.random()
    assert np.array_equal(fresh.memory.frames, agent.memory.frames)


def test_plain_keras_loads_the_checkpoint_without_project_code(tmp_path, tiny_config):
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {})
    state = [0.1, -0.2, 0.03, 0.4]
    expected = agent.networks.predict(np.array(state, np.float32))
    code = ("import json, numpy, keras;"
            f"m = keras.models.load_model({str(path)!r}, compile=False);"
            f"print(json.dumps(m(numpy.array([{state}], 'float32')).numpy()[0].tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert np.allclose(json.loads(out.stdout.strip().splitlines()[-1]), expected, atol=1e-6)


def test_a_crash_mid_save_keeps_the_old_checkpoint_and_its_replay(tmp_path, tiny_config,
                                                                   monkeypatch, capsys):
    import training
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 1}, with_replay=True)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(checkpoint, "_checksum", crash)
    later = trained_agent(tiny_config, steps=60)
    run = training.Run(tmp_path, {"episode": 2})
    assert training.save_checkpoint(later, run, tiny_config, with_replay=True) is None
    assert "checkpoint not written (disk full); the previous one is intact" in capsys.readouterr().err
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir() if "partial" in p.name) == []
    meta, _ = checkpoint.inspect(path)
    assert meta["episode"] == 1
    restored = make_agent(tiny_config)
    assert "restored: 40 transitions" in checkpoint.restore(path, restored, meta)


def test_truncated_and_foreign_files_are_refused(tmp_path, tiny_config):
    path = checkpoint.save(tmp_path / "checkpoint.h5", trained_agent(tiny_config), {})
    cut = tmp_path / "cut.h5"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(UserError, match="truncated|damaged"):
        checkpoint.inspect(cut)
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    with pytest.raises(UserError, match="not a readable HDF5"):
        checkpoint.inspect(text)
    with h5py.File(tmp_path / "other.h5", "w") as handle:
        handle["x"] = 1
    with pytest.raises(UserError, match="not a checkpoint"):
        checkpoint.inspect(tmp_path / "other.h5")
    with pytest.raises(UserError, match="no such"):
        checkpoint.inspect(tmp_path / "missing.h5")


def test_flipped_weights_fail_the_checksum(tmp_path, tiny_config):
    path = checkpoint.save(tmp_path / "checkpoint.h5", trained_agent(tiny_config), {})
    with h5py.File(path, "a") as handle:
        names = []
        handle["model_weights"].visit(names.append)
        dataset = next(handle["model_weights"][n] for n in names
                       if isinstance(handle["model_weights"][n], h5py.Dataset))
        dataset[...] = dataset[()] + 1.0
    with pytest.raises(UserError, match="checksum"):
        checkpoint.inspect(path)


def test_a_lambda_layer_is_refused(tmp_path, tiny_config):
    path = checkpoint.save(tmp_path / "checkpoint.h5", trained_agent(tiny_config), {})
    with h5py.File(path, "a") as handle:
        config = json.loads(handle.attrs["model_config"])
        config["config"]["layers"].append({"class_name": "Lambda", "module": "keras.layers",
                                           "config": {"function": "os.system"}})
        handle.attrs["model_config"] = json.dumps(config)
    with pytest.raises(UserError, match="code to run"):
        checkpoint.inspect(path)


def test_shape_guard_names_both_sides(tiny_config):
    meta = {"input_dimension": [4], "total_action": 2, "env_id": "CartPole-v1"}
    with pytest.raises(UserError, match=r"\(4,\).*2 actions.*\(4, 84, 84\).*9 actions"):
        checkpoint.check_fits("c.h5", meta, (4, 84, 84), 9, "ALE/MsPacman-v5")


def test_a_checkpoint_of_another_format_is_refused_naming_both_versions(tmp_path, tiny_config):
    path = checkpoint.save(tmp_path / "checkpoint.h5", trained_agent(tiny_config), {})
    meta, _ = checkpoint.inspect(path)
    assert meta["version"] and meta["env_id"] == tiny_config.env_id
    with h5py.File(path, "a") as handle:
        handle[checkpoint.GROUP].attrs["meta"] = json.dumps({**meta, "format": 99,
                                                             "version": "9.0"})
    expected = rf"format 99 \(tool version 9\.0\).*\(version {VERSION}\) reads format 1"
    with pytest.raises(UserError, match=expected):
        checkpoint.inspect(path)
