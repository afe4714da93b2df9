"""The thesis's `evaluate` (chapter 5.4.4): the agent plays with epsilon_test, and what its
scores say (or that a stop cut the test short, so they say nothing); and the protocol a test
ran under, in words."""
import gymnasium as gym
import numpy as np

from keras_dqn.environment import frames_per_step


def evaluate(agent, env, pipeline, episodes=None, frames=None, stop=None, seed=None):
    """Play with epsilon_test: `episodes` whole games, or whole games until `frames` are used,
    counted as the thesis's `frame_counter` counts them (figure 5.43): one per reset and one per
    env step (an agent step, `frameskip` emulator frames). Returns mean, std, max, min (None when
    no game finished), the episodes played and their scores, and `complete`: False when a stop
    cut the test short, so its figures are not the test's result."""
    agent.wait()  # the learner thread's burst in flight, if any: play its weights
    scores, used, cut = [], 0, False

    def budget_left():
        return len(scores) < episodes if episodes is not None else used < frames

    def stopped():
        return stop is not None and stop.requested
    while budget_left() and not stopped():
        observation, _ = env.reset(seed=seed if not scores else None)
        state, _ = pipeline.reset(observation)
        score, done = 0.0, False
        used += 1
        while not (done or stopped()):
            observation, reward, terminated, truncated, _ = env.step(
                agent.choose_action(state, testing=True))
            state, _ = pipeline.step(observation)
            score += float(reward)
            used += 1
            done = terminated or truncated
        if done:
            scores.append(score)
        else:  # a game the stop cut short is not counted, and the test is not whole
            cut = True
    return summarize(scores, not (cut or budget_left()), episodes, frames)


def summarize(scores, complete, episodes=None, frames=None):
    """The test's figures over `scores`; `episodes` or `frames` is the budget it was given."""
    values = np.asarray(scores, dtype=np.float64)
    stats = ({name: float(getattr(values, name)()) for name in ("mean", "std", "max", "min")}
             if len(values) else dict.fromkeys(("mean", "std", "max", "min")))
    budget = ({"requested_episodes": episodes} if episodes is not None
              else {"requested_frames": frames})
    return {**stats, "episodes": len(scores), "complete": complete, **budget, "scores": scores}


def describe(result, what="test"):
    """One line for a test's result; a stopped one says so and what it played."""
    played = result["episodes"]
    wanted = (f"{result['requested_episodes']} episodes" if "requested_episodes" in result
              else f"{result['requested_frames']:,} frames")
    if not played:
        figures = "no episode finished"
    else:
        figures = (f"{result['mean']:.1f} ± {result['std']:.1f} over {played} episode"
                   f"{'s' if played > 1 else ''} (max {result['max']:g}, min {result['min']:g})")
    if not result["complete"]:
        return f"{what} stopped before its {wanted} were played: {figures}; not a result"
    return f"{what}: {figures}"


def protocol(config, env, episodes):
    """The test's protocol in words, as papers state it, each part read from the env built:
    the episodes, epsilon, what a game is, the scores, the cap on a game's length, ALE's
    sticky actions and whatever a wrapper says of itself (`protocol_note`)."""
    layers = list(wrappers(env))
    parts = [f"{episodes} episode{'s' if episodes != 1 else ''}",
             f"epsilon {config.epsilon_test:g}"]
    ale = getattr(env.unwrapped, "ale", None)
    if ale is not None:  # the attribute as gymnasium's AtariPreprocessing names it
        parts.append("a game ends at each lost life"
                     if any(getattr(layer, "terminal_on_life_loss", False) for layer in layers)
                     else "whole games (every life)")
    parts.append(_scores(layers))
    parts += _cap(env, ale)
    if config.action_repeat > 1 and ale is None:
        parts.append(f"{config.action_repeat} env steps per agent step")
    return ", ".join(parts + [layer.protocol_note() for layer in layers
                              if hasattr(layer, "protocol_note")])


def wrappers(env):
    """The env and every layer under it, outermost first."""
    while env is not None:
        yield env
        env = getattr(env, "env", None)


def _scores(layers):
    changed = [type(layer).__name__ for layer in layers if isinstance(layer, gym.RewardWrapper)]
    return f"scores as {', '.join(changed)} changes them" if changed else "scores unclipped"


def _cap(env, ale):
    if ale is None:
        limit = env.spec.max_episode_steps if env.spec else None
        return [f"a game capped at {limit:,} env steps"] if limit else []
    frames, per_step = ale.getInt("max_num_frames_per_episode"), frames_per_step(env)
    sticky = [f"sticky actions {ale.getFloat('repeat_action_probability'):g}"]
    if frames and per_step:
        return [f"a game capped at {frames // per_step:,} agent steps ({frames:,} frames)"] + sticky
    return ([f"a game capped at {frames:,} frames"] if frames else []) + sticky
