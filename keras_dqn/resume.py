"""Resuming a run where it stopped: everything a checkpoint keeps besides the agent.

- the env's state between two steps (`snapshot_env` / `restore_env`): ALE's emulator, classic
  control's state vector, their RNGs and the wrappers' counters;
- the game in progress (`save_game` / `resume_games`): lane 0's env, frame stack, score and
  losses, paired with the replay memory's open episode (a lane that starts a new game closes
  its open episode instead);
- the evaluation a stop cut short (`cut_short` / `take_pending`): the test RNG goes back to
  where it was and the resumed run plays that evaluation first, whole.

The agent's own state (weights, optimizer, counters, RNGs, the replay memory and the save id
that pairs the replay file with its `.h5`) is `checkpoint.py`'s.
"""
import gymnasium as gym
import numpy as np


def _layers(env):
    """The env's wrappers and its base, but those that keep no game state (a video recorder):
    a run saved with them resumes without them, and the other way round."""
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return [layer for layer in layers if not getattr(layer, "resume_transparent", False)]


def _base_kind(base):
    module = type(base).__module__
    if module.startswith("ale_py"):
        return "ale"
    if module.startswith("gymnasium.envs.classic_control") and hasattr(base, "state"):
        return "classic"
    return None


def snapshot_env(env):
    """The env's state between two steps, wrappers included, as (plain values, arrays), or
    None where it cannot be captured (a Box2D world): a resumed run then starts a new episode.
    ALE saves its emulator with its RNG; classic control its `state` vector; both their
    `np_random`; Gymnasium's TimeLimit its step count; our wrappers their counters."""
    layers = _layers(env)
    base = layers[-1]
    kind = _base_kind(base)
    if kind is None:
        return None
    values = {"layers": [type(layer).__name__ for layer in layers], "kind": kind,
              "np_random": base.np_random.bit_generator.state}
    arrays = {}
    for depth, layer in enumerate(layers[:-1]):
        if isinstance(layer, gym.wrappers.TimeLimit):
            values[f"{depth}.elapsed"] = layer._elapsed_steps
        if hasattr(layer, "get_state"):
            own_values, own_arrays = layer.get_state()
            values.update({f"{depth}.{k}": v for k, v in own_values.items()})
            arrays.update({f"{depth}.{k}": v for k, v in own_arrays.items()})
    if kind == "ale":
        state = base.ale.cloneState(include_rng=True).serialize()
        arrays["ale"] = np.frombuffer(state, dtype=np.uint8)
    else:
        arrays["state"] = np.asarray(base.state)
        values["steps_beyond_terminated"] = getattr(base, "steps_beyond_terminated", None)
    return values, arrays


def restore_env(env, values, arrays):
    """Put `snapshot_env`'s state back into an env built by the same settings (reset once);
    False, changing nothing, when the env's layers differ from the snapshot's."""
    layers = _layers(env)
    base = layers[-1]
    if [type(layer).__name__ for layer in layers] != values["layers"] or \
            _base_kind(base) != values["kind"]:
        return False
    for depth, layer in enumerate(layers[:-1]):
        if isinstance(layer, gym.wrappers.TimeLimit):
            layer._elapsed_steps = int(values[f"{depth}.elapsed"])
        if hasattr(layer, "set_state"):
            prefix = f"{depth}."
            layer.set_state({k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)},
                            {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})
    base.np_random.bit_generator.state = values["np_random"]
    if values["kind"] == "ale":
        import ale_py
        base.ale.restoreState(ale_py.ALEState(arrays["ale"].tobytes()))
    else:
        base.state = np.array(arrays["state"])
        if "steps_beyond_terminated" in values and hasattr(base, "steps_beyond_terminated"):
            base.steps_beyond_terminated = values["steps_beyond_terminated"]
    return True


def save_game(game, envs):
    """Lane 0's game in progress with its env and frame stack as (plain values, arrays) for a
    checkpoint, or None where the env's state cannot be captured (parallel envs live in
    their worker processes; a Box2D world has no snapshot)."""
    env_state = None if envs.parallel else snapshot_env(envs.env)
    if env_state is None:
        return None
    env_values, env_arrays = env_state
    values = {"env": env_values, "score": game.score, "steps": game.steps,
              "lives": int(game.lives)}
    arrays = {"state": np.asarray(game.state), "losses": np.asarray(game.losses, np.float64),
              **{f"env.{name}": array for name, array in env_arrays.items()}}
    return values, arrays


def _resumed_game(game, envs, saved):
    """`game` (lane 0's new game) set to the saved one, its env put back; False if the saved
    game does not fit this env."""
    values, arrays = saved
    env_arrays = {name[4:]: array for name, array in arrays.items() if name.startswith("env.")}
    if envs.parallel or not restore_env(envs.env, values["env"], env_arrays):
        return False
    envs.drop_recording()
    game.state = game.pipeline.resume(arrays["state"])
    game.lives, game.score, game.steps = values["lives"], float(values["score"]), int(values["steps"])
    game.losses = arrays["losses"].tolist()
    return True


def resume_games(agent, envs, games, saved):
    """Go on with the checkpoint's game in progress (`saved`) in lane 0 where it fits; every
    lane that starts a new game instead closes its open episode in the replay memory.
    Returns whether the saved game goes on."""
    resumed = saved is not None and _resumed_game(games[0], envs, saved)
    for lane in range(len(games)):
        if lane > 0 or not resumed:
            agent.memory.lane(lane).abandon_episode()
    return resumed


def cut_short(agent, run, test_rng_state):
    """An evaluation a stop cut short: its draws are taken back and the run marks it pending,
    so the resumed run plays it whole, as an uninterrupted run would."""
    agent.test_rng.bit_generator.state = test_rng_state
    run.eval_pending = True


def take_pending(run):
    """Whether an evaluation was cut short before the checkpoint (it is then due first)."""
    pending, run.eval_pending = run.eval_pending, False
    return pending
