"""Checkpoints: one `.h5` that is a complete Keras model plus the agent's state beside it.

`keras.models.load_model(path, compile=False)` on the file gives the online network alone.
The group `dqn_agent` in the same file holds the rest: settings, counters, epsilon, target
weights, optimizer variables, the NumPy RNG state and a CRC32 over every array and attribute
(format 3; formats 1 and 2, version 0.1's, still load: their flat settings are read as
this version's, and format 1's CRC32 covers the arrays only). The replay
memory goes to a sibling `<name>.replay.npz` (plain arrays, no pickle), paired with its `.h5`
by a save id.

Every write goes to a temporary file that is fsynced and then renamed over the old one, so a
crash at any moment leaves the previous checkpoint whole. The `.h5`'s rename is the one commit
point: a new replay waits under `<name>.replay.next.npz` until the `.h5` that names its save id
is in place, and only then replaces the old replay; a failed save removes what it wrote, and
the next save first settles a replay that a kill left waiting. `inspect` and the checks in it use h5py
only (no TensorFlow), so a bad file is refused at once.
"""
import contextlib
import json
import logging
import os
import zlib
from pathlib import Path

import h5py
import numpy as np

from keras_dqn import plugin as plugin_module
from keras_dqn.config import VERSION
from keras_dqn.legacy import upgrade_settings
from keras_dqn.errors import UserError

GROUP = "dqn_agent"
FORMAT = 3  # written; 3: settings name their report and leave unset values None
READABLE = (1, 2, 3)  # 2: the CRC32 covers every attribute; 1: the arrays only
ALLOWED_MODULES = ("keras", "builtins")  # and their submodules (keras.src.layers, ...)
UNCHECKED_ATTRIBUTES = ("crc32", "complete")


def replay_path(path):
    path = Path(path)
    return path.with_name(path.stem + ".replay.npz")


def _next_replay_path(path):
    return replay_path(path).with_suffix(".next.npz")


def _replay_of(path, save_id):
    """The replay file saved with the checkpoint whose save id is `save_id`, or None."""
    for candidate in (replay_path(path), _next_replay_path(path)):
        if candidate.exists():
            try:
                with np.load(candidate, allow_pickle=False) as arrays:
                    if str(arrays["save_id"]) == save_id:
                        return candidate
            except Exception:  # cut off, damaged (BadZipFile, EOFError, ...) or foreign
                continue
    return None


def _replay_checksum(arrays):
    """CRC32 over the replay's arrays by name; the `.h5` records it, under its own checksum."""
    crc = 0
    for name in sorted(arrays):  # over the arrays' own memory: a 7 GB replay is not copied
        crc = zlib.crc32(name.encode(), crc)
        crc = zlib.crc32(np.ascontiguousarray(arrays[name]).reshape(-1).view(np.uint8), crc)
    return crc


def _read_replay(replay, meta):
    """The arrays of the replay file `replay`, when they are the ones its checkpoint's save
    wrote (save id and CRC32); ValueError saying why not."""
    try:
        with np.load(replay, allow_pickle=False) as handle:
            arrays = {name: handle[name] for name in handle.files}
    except Exception as error:  # BadZipFile, EOFError, zlib.error, ...: a damaged file
        raise ValueError(f"damaged: {type(error).__name__}") from None
    if str(arrays.pop("save_id", "")) != meta["save_id"]:
        raise ValueError("it was saved with another checkpoint")
    expected = meta.get("replay_crc32")  # none before version 0.3.1
    if expected is not None and _replay_checksum(arrays) != expected:
        raise ValueError("checksum mismatch: damaged or edited")
    return arrays


def fsync_rename(tmp, path):
    """Make `tmp` durable, then atomically put it at `path`."""
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    directory = os.open(Path(path).parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def _objects(handle):
    """(name, object) of the file's root and every group and dataset in it, in a fixed order."""
    names = []
    handle.visit(names.append)
    return [("/", handle)] + [(name, handle[name]) for name in sorted(names)]


def _datasets(handle):
    """(name, array) of the model's weights and the agent group's arrays, in a fixed order."""
    for name, item in _objects(handle):
        if isinstance(item, h5py.Dataset) and name.startswith(("model_weights/", GROUP + "/")):
            yield name, item[()]


def _attribute_bytes(value):
    if isinstance(value, str):
        return value.encode()
    array = np.asarray(value)
    if array.dtype.kind in "OSU":  # strings (Keras's layer and weight names): by their text
        return "\0".join(str(item) for item in array.ravel().tolist()).encode()
    return np.ascontiguousarray(array).tobytes()


def _checksum(handle, attributes=True):
    """CRC32 over every array and every attribute (settings, counters, RNG states, the model
    configuration, ...) but the checksum and the completeness mark themselves; format 1's
    (`attributes=False`) over the arrays `_datasets` gives only."""
    if not attributes:
        crc = 0
        for name, array in _datasets(handle):
            crc = zlib.crc32(name.encode(), crc)
            crc = zlib.crc32(np.ascontiguousarray(array).tobytes(), crc)
        return crc
    crc = 0
    for name, item in _objects(handle):
        crc = zlib.crc32(name.encode(), crc)
        for key in sorted(item.attrs):
            if key not in UNCHECKED_ATTRIBUTES:
                crc = zlib.crc32(key.encode(), crc)
                crc = zlib.crc32(_attribute_bytes(item.attrs[key]), crc)
        if isinstance(item, h5py.Dataset):
            crc = zlib.crc32(np.ascontiguousarray(item[()]).tobytes(), crc)
    return crc


def _write_arrays(group, name, arrays):
    sub = group.create_group(name)
    for i, array in enumerate(arrays):
        sub.create_dataset(f"{i:04d}", data=np.asarray(array))


def _read_arrays(group, name):
    sub = group[name]
    return [sub[key][()] for key in sorted(sub)]


def _saved_id(path):
    """The save id of the checkpoint at `path`, or None where there is none to read."""
    try:
        with h5py.File(path, "r") as handle:
            return json.loads(handle[GROUP].attrs["meta"])["save_id"]
    except (OSError, KeyError, ValueError):
        return None


def _settle_replay(path):
    """Finish what a save cut short between its commit and the replay's rename: a waiting
    replay that the `.h5` names goes into place; one it does not name is stale and goes."""
    waiting = _next_replay_path(path)
    if not waiting.exists():
        return
    if _replay_of(path, _saved_id(path)) == waiting:
        fsync_rename(waiting, replay_path(path))
    else:
        waiting.unlink()


def save(path, agent, state, with_replay=False, episode=None):
    """Write `agent` (and `state`: run counters such as episode, best_mean) to `path`;
    `episode`, (plain values, arrays), is the game in progress, so a resumed run goes on
    with it. A failure leaves no new file behind and the previous checkpoint as it was."""
    path = Path(path)
    save_id = f"{agent.step_count}-{os.getpid()}-{np.random.default_rng().integers(1 << 62)}"
    tmp = path.with_name(path.stem + ".partial.h5")
    tmp_replay = replay_path(path).with_suffix(".partial")
    _settle_replay(path)
    try:
        if with_replay:
            arrays = agent.memory.state_dict()
            state = {**state, "replay_crc32": _replay_checksum(arrays)}
            with open(tmp_replay, "wb") as handle:
                np.savez(handle, save_id=np.array(save_id), **arrays)
            fsync_rename(tmp_replay, _next_replay_path(path))
        _write_h5(tmp, agent, state, with_replay, episode, save_id)
        fsync_rename(tmp, path)  # the commit point
    except BaseException:
        written = [tmp, tmp_replay] + ([_next_replay_path(path)] if with_replay else [])
        for partial in written:  # a waiting replay here is this save's: settled above
            partial.unlink(missing_ok=True)
        raise
    if with_replay:
        fsync_rename(_next_replay_path(path), replay_path(path))
    return path


def _write_h5(tmp, agent, state, with_replay, episode, save_id):
    logging.getLogger("absl").setLevel(logging.ERROR)  # Keras calls .h5 "legacy"; it is our format
    agent.networks.model.save(tmp)
    networks = agent.networks
    with h5py.File(tmp, "a") as handle:
        group = handle.create_group(GROUP)
        meta = {
            "format": FORMAT, "version": VERSION, "env_id": agent.config.env_id,
            "input_dimension": list(agent.input_dimension), "total_action": agent.total_action,
            "frame_dtype": agent.memory.frame_dtype.name, "step_count": agent.step_count,
            "training_count": agent.training_count, "epsilon": agent.epsilon,
            "save_id": save_id, "replay_saved": bool(with_replay),
            "precision": networks.precision, "cpu_kernels": networks.cpu_kernels, **state,
        }
        group.attrs["meta"] = json.dumps(meta)
        group.attrs["settings"] = agent.config.to_json()
        group.attrs["rng"] = json.dumps(agent.rng.bit_generator.state)
        group.attrs["test_rng"] = json.dumps(agent.test_rng.bit_generator.state)
        _write_arrays(group, "target_weights", networks.target_weights())
        _write_arrays(group, "optimizer", [v.numpy() for v in networks.optimizer.variables])
        if episode is not None:
            values, arrays = episode
            sub = group.create_group("episode")
            sub.attrs["values"] = json.dumps(values)
            for name, array in arrays.items():
                sub.create_dataset(name, data=np.asarray(array))
        group.attrs["crc32"] = _checksum(handle)
        group.attrs["complete"] = True


def _refuse(path, why):
    raise UserError(f"{path}: {why}")


def _allowed(module):
    return any(module == name or module.startswith(name + ".") for name in ALLOWED_MODULES)


def _check_layers(path, model_config):
    """Nothing in a checkpoint may run code: only Keras's own classes, no Lambda layers."""
    def walk(node):
        if isinstance(node, dict):
            if node.get("class_name") == "Lambda" or (
                    node.get("module") and not _allowed(str(node["module"]))):
                _refuse(path, f"refused: it names code to run ({node.get('class_name')} from "
                              f"{node.get('module')}); only plain Keras layers are loaded")
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)
    walk(model_config)


def inspect(path, plugins=None):
    """Verify a checkpoint file and return its metadata and settings (the Config of the
    plug-in they name, found in `plugins` as `plugin.find` finds it). Every problem is a
    UserError with a one-line message."""
    path = Path(path)
    if not path.exists():
        _refuse(path, "no such checkpoint file; give the path of a checkpoint.h5 or *_best.h5")
    if path.is_dir():
        _refuse(path, "is a folder; give the checkpoint file inside it, e.g. checkpoint.h5")
    try:
        handle = h5py.File(path, "r")
    except Exception:  # OSError; a flipped bit in HDF5's own structures may be anything
        _refuse(path, "not a readable HDF5 file (truncated or not a checkpoint); "
                      "use an earlier checkpoint or start a new run")
    try:
        with handle:
            return _verified(path, handle, plugins)
    except UserError:
        raise
    except Exception as error:  # any damage inside the file (h5py: RuntimeError, KeyError, ...)
        _refuse(path, f"damaged checkpoint ({type(error).__name__}); use an earlier one")


def _verified(path, handle, plugins):
    if GROUP not in handle or "model_config" not in handle.attrs:
        _refuse(path, "not a checkpoint of this tool (no agent state in it)")
    group = handle[GROUP]
    if not group.attrs.get("complete", False):
        _refuse(path, "incomplete checkpoint (the write was interrupted); use an earlier one")
    meta = json.loads(group.attrs["meta"])
    if meta.get("format") not in READABLE:  # another format may check itself otherwise
        _refuse(path, f"checkpoint format {meta.get('format')} (tool version "
                      f"{meta.get('version')}); this tool (version {VERSION}) reads "
                      f"formats {', '.join(map(str, READABLE))}")
    model_config = json.loads(handle.attrs["model_config"])
    if not isinstance(model_config, dict) or not model_config.get("config"):
        _refuse(path, "its network has no layers (an empty model configuration); use an "
                      "earlier checkpoint")
    _check_layers(path, model_config)
    if _checksum(handle, attributes=meta["format"] >= 2) != int(group.attrs["crc32"]):
        _refuse(path, "checksum mismatch: the file is damaged or was edited; use an "
                      "earlier checkpoint")
    _check_counters(path, meta)
    return meta, _settings(path, group.attrs["settings"], plugins)


def _count(value):
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value


# what each counter of a checkpoint must be, where it has it (older formats lack some)
COUNTERS = {
    "step_count": ("a count", _count), "training_count": ("a count", _count),
    "episode": ("a count", _count), "total_action": ("a count above 0", lambda v: _count(v) and v > 0),
    "input_dimension": ("a list of sizes", lambda v: isinstance(v, list) and len(v) > 0
                        and all(_count(x) and x > 0 for x in v)),
    "epsilon": ("a number from 0 to 1", lambda v: _number(v) and 0 <= v <= 1),
    "best_mean": ("a number", _number), "wall_time": ("seconds", lambda v: _number(v) and v >= 0),
    "eval_pending": ("true or false", lambda v: isinstance(v, bool)),
    "replay_saved": ("true or false", lambda v: isinstance(v, bool)),
    "save_id": ("text", lambda v: isinstance(v, str)),
    "best_path": ("a path or null", lambda v: v is None or isinstance(v, str)),
    "replay_crc32": ("a checksum", _count),
}


def _check_counters(path, meta):
    """The counters pass the checks settings pass: a file re-signed with a negative step
    count or an epsilon of 3 is refused here, before any of it is used."""
    for name, (what, ok) in COUNTERS.items():
        if name in meta and not ok(meta[name]):
            _refuse(path, f"its {name} is {meta[name]!r}, not {what}; the file was edited: "
                          f"use an earlier checkpoint")


def _settings(path, text, plugins):
    """The saved settings as the Config of the report they name (version 0.1's upgraded),
    validated as --set values are."""
    try:
        text = upgrade_settings(text)
        name = json.loads(text)["report"]
        return plugin_module.find(name, plugins or {}).config_class.from_json(text)
    except UserError as error:
        _refuse(path, f"its stored settings are refused: {error}")
    except ImportError as error:  # the report's package, not the file
        _refuse(path, f"its report's package cannot be imported ({error}); reinstall it")


def check_fits(path, meta, input_dimension, total_action, env_id):
    saved = (tuple(meta["input_dimension"]), meta["total_action"])
    here = (tuple(input_dimension), total_action)
    if saved != here:
        raise UserError(f"{path}: the checkpoint takes states {saved[0]} and has {saved[1]} actions "
                        f"({meta['env_id']}), but {env_id} gives states {here[0]} with "
                        f"{here[1]} actions; use a checkpoint made for {env_id}")


def _same_save(path, group, meta):
    """The file at `path` is still the one `inspect` read: no other process saved over it
    since (a --load from a folder that another run writes)."""
    if json.loads(group.attrs["meta"]).get("save_id") != meta.get("save_id"):
        raise UserError(f"{path} was saved over while this run read it (another process "
                        f"writes that folder); load it again when that process is done")


def read_episode(path, meta):
    """The game in progress saved with a checkpoint, (plain values, arrays), or None."""
    with _agent_group(path, meta) as group:
        if "episode" not in group:
            return None
        sub = group["episode"]
        return json.loads(sub.attrs["values"]), {name: sub[name][()] for name in sub}


def load_network(path):
    """The online network of an inspected checkpoint; one line where Keras cannot rebuild it
    (a layer class this Keras does not have, a configuration that does not build)."""
    import keras
    try:
        return keras.models.load_model(path, compile=False, safe_mode=True)
    except Exception as error:
        first = str(error).strip().splitlines()[0][:160] if str(error).strip() else ""
        _refuse(path, f"its network cannot be rebuilt by Keras {keras.__version__} "
                      f"({type(error).__name__}: {first}); use an earlier checkpoint")


@contextlib.contextmanager
def _agent_group(path, meta):
    """The agent group of the save that `inspect` read, open for reading; one line where the
    file no longer gives what it should (h5py's KeyError, RuntimeError, OSError)."""
    try:
        with h5py.File(path, "r") as handle:
            group = handle[GROUP]
            _same_save(path, group, meta)
            yield group
    except UserError:
        raise
    except Exception as error:
        _refuse(path, f"damaged checkpoint ({type(error).__name__}); use an earlier one")


def _read_state(path, meta):
    """(target weights, optimizer values, RNG state, test RNG state or None)."""
    with _agent_group(path, meta) as group:  # after the model's read: both were this save's
        test_rng = json.loads(group.attrs["test_rng"]) if "test_rng" in group.attrs else None
        return (_read_arrays(group, "target_weights"), _read_arrays(group, "optimizer"),
                json.loads(group.attrs["rng"]), test_rng)


def restore(path, agent, meta, with_replay=True):
    """Load weights, target, optimizer, counters, RNG and (if saved and matching) the replay.
    Returns a note about the replay for the log."""
    loaded = load_network(path)
    networks = agent.networks
    shapes = [w.shape for w in networks.model.get_weights()]
    if [w.shape for w in loaded.get_weights()] != shapes:
        raise UserError(f"{path}: its network's layers do not match the settings stored with it")
    target, optimizer_values, rng, test_rng = _read_state(path, meta)
    if len(optimizer_values) != len(networks.optimizer.variables):
        raise UserError(f"{path}: optimizer state does not fit (optimizer setting changed?)")
    networks.set_weights(loaded.get_weights())
    networks.target_model.set_weights(target)
    for variable, value in zip(networks.optimizer.variables, optimizer_values):
        variable.assign(value)
    if networks.config.lr_decay_steps is None:  # a constant rate: the settings' (--set) wins
        networks.optimizer.learning_rate = networks.config.learning_rate
    agent.rng.bit_generator.state = rng
    if test_rng is not None:
        agent.test_rng.bit_generator.state = test_rng
    agent.step_count = int(meta["step_count"])
    agent.training_count = int(meta["training_count"])
    agent.update_epsilon()
    return _restore_replay(path, agent, meta) if with_replay else None


def _restore_replay(path, agent, meta):
    if not meta.get("replay_saved"):
        return "replay memory not saved with this checkpoint: it starts empty"
    replay = _replay_of(path, meta["save_id"]) or replay_path(path)
    if not replay.exists():
        return f"{replay.name} is missing: replay memory starts empty"
    try:
        agent.memory.load_state_dict(_read_replay(replay, meta), agent.total_action)
    except ValueError as error:
        return f"{replay.name} not used ({error}): replay memory starts empty"
    except Exception as error:  # a file without a checksum (before 0.3.1) edited by hand
        return (f"{replay.name} not used (not a replay this tool wrote: "
                f"{type(error).__name__}): replay memory starts empty")
    return f"replay memory restored: {len(agent.memory):,} transitions"


def differences(path_a, path_b):
    """Names of what differs between two checkpoints: every weight, target and optimizer
    array, the game in progress, the counters, epsilon, the RNG states and the replay memory.
    Empty when a resumed run equals an uninterrupted one (`bench/bench_resume.py`)."""
    def contents(path):
        with h5py.File(path, "r") as handle:
            items = dict(_datasets(handle))
            group = handle[GROUP]
            meta = json.loads(group.attrs["meta"])
            for key in ("step_count", "training_count", "epsilon", "episode", "best_mean"):
                items[f"meta/{key}"] = meta.get(key)
            for key in ("rng", "test_rng"):
                items[key] = group.attrs[key]
            if "episode" in group:
                items["episode"] = group["episode"].attrs["values"]
        replay = _replay_of(path, meta["save_id"])
        if replay is not None:
            with np.load(replay, allow_pickle=False) as arrays:
                items.update({f"replay/{k}": arrays[k] for k in arrays.files if k != "save_id"})
        return items

    a, b = contents(path_a), contents(path_b)
    return sorted(name for name in a.keys() | b.keys()
                  if name not in a or name not in b or not np.array_equal(a[name], b[name]))
