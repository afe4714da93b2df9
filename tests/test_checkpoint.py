import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from keras_dqn import checkpoint
from keras_dqn.config import VERSION
from keras_dqn.errors import UserError
from tests.conftest import make_agent, trained_agent


def flip_a_weight(path):
    """Change the first weight array of the saved model by hand (the checksum must notice)."""
    with h5py.File(path, "a") as handle:
        names = []
        handle["model_weights"].visit(names.append)
        dataset = next(handle["model_weights"][n] for n in names
                       if isinstance(handle["model_weights"][n], h5py.Dataset))
        dataset[...] = dataset[()] + 1.0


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
    from keras_dqn import callbacks
    from keras_dqn.run_folder import Run
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 1}, with_replay=True)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(checkpoint, "_checksum", crash)
    later = trained_agent(tiny_config, steps=60)
    run = Run(tmp_path, {"episode": 2})
    assert callbacks.save_checkpoint(later, run, tiny_config, with_replay=True) is None
    assert "checkpoint.h5 not written (disk full); the previous one is intact" in capsys.readouterr().err
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.h5",
                                                          "checkpoint.replay.npz"]
    meta, _ = checkpoint.inspect(path)
    assert meta["episode"] == 1
    restored = make_agent(tiny_config)
    assert "restored: 40 transitions" in checkpoint.restore(path, restored, meta)


def test_a_replay_left_waiting_by_a_kill_is_settled_by_the_next_save(tmp_path, tiny_config,
                                                                     monkeypatch):
    """A kill between the .h5's commit and the replay's rename leaves the committed replay
    under .replay.next.npz; the next save puts it in place before writing its own, so a
    failure of that save still leaves the committed checkpoint with its replay."""
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 1}, with_replay=True)
    waiting = tmp_path / "checkpoint.replay.next.npz"
    (tmp_path / "checkpoint.replay.npz").rename(waiting)  # as the kill left it

    def crash(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(checkpoint, "_checksum", crash)
    with pytest.raises(OSError):
        checkpoint.save(path, trained_agent(tiny_config, steps=60), {"episode": 2}, True)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.h5",
                                                          "checkpoint.replay.npz"]
    meta, _ = checkpoint.inspect(path)
    assert "restored: 40 transitions" in checkpoint.restore(path, make_agent(tiny_config), meta)


@pytest.mark.parametrize("edit", ["settings", "meta", "rng", "episode", "model_config",
                                  "layer_names"])
def test_every_attribute_is_covered_by_the_checksum(tmp_path, tiny_config, edit):
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 4},
                           episode=({"score": 3.0}, {"state": np.zeros(4)}))
    with h5py.File(path, "a") as handle:
        group = handle[checkpoint.GROUP]
        if edit == "settings":
            group.attrs["settings"] = tiny_config.replace(learning_rate=0.5).to_json()
        elif edit == "meta":
            group.attrs["meta"] = json.dumps({**json.loads(group.attrs["meta"]),
                                              "step_count": 10 ** 6})
        elif edit == "rng":
            group.attrs["rng"] = json.dumps(np.random.default_rng(7).bit_generator.state)
        elif edit == "episode":
            group["episode"].attrs["values"] = json.dumps({"score": 999.0})
        elif edit == "model_config":
            config = json.loads(handle.attrs["model_config"])
            config["config"]["name"] = "renamed"
            handle.attrs["model_config"] = json.dumps(config)
        else:
            names = handle["model_weights"].attrs["layer_names"]
            handle["model_weights"].attrs["layer_names"] = names[::-1]
    with pytest.raises(UserError, match="checksum mismatch"):
        checkpoint.inspect(path)


@pytest.mark.parametrize("module, refused", [("keras_evil", True), ("kerasx.layers", True),
                                             ("builtins_more", True), ("os", True),
                                             ("keras.src.layers", False), ("keras", False)])
def test_the_module_allowlist_matches_whole_module_names(module, refused):
    model_config = {"class_name": "Dense", "module": module, "config": {}}
    if refused:
        with pytest.raises(UserError, match="code to run"):
            checkpoint._check_layers("c.h5", model_config)
    else:
        checkpoint._check_layers("c.h5", model_config)


def test_the_best_so_far_rises_only_once_its_file_is_written(tmp_path, tiny_config, monkeypatch,
                                                             capsys):
    from keras_dqn.callbacks import keep_if_best
    from keras_dqn.run_folder import Run
    agent = trained_agent(tiny_config)
    run = Run(tmp_path)

    def crash(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(checkpoint, "_checksum", crash)
    keep_if_best(agent, run, tiny_config, 50.0, "50.0_best.h5")
    assert run.best_mean == -np.inf and run.best_path is None
    assert "50.0_best.h5 not written (disk full); there is no earlier one" in capsys.readouterr().err
    monkeypatch.undo()
    keep_if_best(agent, run, tiny_config, 40.0, "40.0_best.h5")  # still a better one
    assert run.best_mean == 40.0 and run.best_path == str(tmp_path / "40.0_best.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["40.0_best.h5"]


def test_the_log_rewrite_on_resume_is_atomic(tmp_path, monkeypatch):
    import csv

    from keras_dqn import run_folder
    log = tmp_path / "log.csv"
    rows = "".join(f"{i},{10 * i},10,1.0,0.5,0.1,{i},1.0,{i}\n" for i in range(1, 6))
    log.write_text(",".join(run_folder.LOG_FIELDS) + "\n" + rows)
    before = log.read_bytes()

    def killed(self, rows):
        raise OSError("killed")
    monkeypatch.setattr(csv.DictWriter, "writerows", killed)
    with pytest.raises(UserError, match=r"log.csv cannot be written \(killed\); it is as it was"):
        run_folder.Run(tmp_path).open_log(step_count=30)  # rows after step 30 are dropped
    assert log.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
    monkeypatch.undo()
    run = run_folder.Run(tmp_path)
    run.open_log(step_count=30)
    run.close()
    assert [r["steps"] for r in csv.DictReader(open(log))] == ["10", "20", "30"]
    with open(log, "a") as handle:  # a row cut off inside its last field by a kill
        handle.write("4,40,10,1.0,0.5,0.1,4,1.0,3")
    run = run_folder.Run(tmp_path)
    run.open_log(step_count=50)
    run.close()
    assert [r["steps"] for r in csv.DictReader(open(log))] == ["10", "20", "30"]
    assert log.read_text().endswith("\n")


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
    flip_a_weight(path)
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
    expected = rf"format 99 \(tool version 9\.0\).*\(version {VERSION}\) reads formats 1, 2, 3"
    with pytest.raises(UserError, match=expected):
        checkpoint.inspect(path)


def test_a_format_1_checkpoint_still_loads_with_its_array_checksum(tmp_path, tiny_config):
    agent = trained_agent(tiny_config)
    path = checkpoint.save(tmp_path / "checkpoint.h5", agent, {"episode": 3}, with_replay=True)
    with h5py.File(path, "a") as handle:  # as version 1 wrote it: the CRC32 over arrays only
        group = handle[checkpoint.GROUP]
        group.attrs["meta"] = json.dumps({**json.loads(group.attrs["meta"]), "format": 1})
        group.attrs["crc32"] = checkpoint._checksum(handle, attributes=False)
    meta, settings = checkpoint.inspect(path)
    assert meta["format"] == 1 and settings == tiny_config
    fresh = make_agent(tiny_config)
    assert "restored: 40 transitions" in checkpoint.restore(path, fresh, meta)
    flip_a_weight(path)  # its arrays are still checked
    with pytest.raises(UserError, match="checksum"):
        checkpoint.inspect(path)
