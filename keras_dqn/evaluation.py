"""The thesis's `evaluate` (chapter 5.4.4): the agent plays with epsilon_test, and what its
scores say (or that a stop cut the test short, so they say nothing); the protocol a test ran
under, in words; and a run's final test (with the best weights, judged against the env's
reward threshold)."""
from pathlib import Path

import gymnasium as gym
import numpy as np

from keras_dqn import checkpoint
from keras_dqn import video
from keras_dqn.environment import frames_per_step, resolve_env_id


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


def evaluation_env(plugin, config, run_dir, record, prefix="eval"):
    """The env tests and evaluations play, with every episode recorded to
    run_dir/videos/PREFIX-episode-K.mp4 when `record`."""
    env, pipeline = plugin.make_env(config, render_mode="rgb_array" if record else None,
                                    for_eval=True)
    if record:
        env = video.EpisodeVideo(env, run_dir / "videos", prefix)
    return env, pipeline


def final_test_due(config, agent, summary):
    """The run's budget is spent (max_steps, or none set) and nothing stopped it."""
    return bool(config.final_eval_episodes and not summary["interrupted"]
                and (config.max_steps is None or agent.step_count >= config.max_steps))


def final_test(plugin, agent, config, run_dir, record, summary, stop):
    """Test for final_eval_episodes (with the best evaluation's weights when final_eval_best,
    the assignment's best_weights) and say whether the env is solved."""
    source, best = "the final weights", summary.get("best_path")
    if config.final_eval_best and best and Path(best).exists():
        checkpoint.inspect(best, {plugin.name: plugin})  # complete and undamaged, or one line
        agent.networks.set_weights(checkpoint.load_network(best).get_weights())
        source = f"the best weights ({Path(best).name})"
    env, pipeline = evaluation_env(plugin, config, run_dir, record, prefix="final-test")
    try:
        words = protocol(config, env, config.final_eval_episodes)
        print(f"final test protocol: {words}", flush=True)
        result = evaluate(agent, env, pipeline, config.final_eval_episodes, stop=stop,
                          seed=config.seed + 10_000)
        result["protocol"] = words
    finally:
        env.close()
    threshold = gym.spec(resolve_env_id(config.env_id)[0]).reward_threshold
    verdict = ""
    if threshold is not None:  # only a whole test is judged
        result["solved"] = result["complete"] and result["mean"] >= threshold
        verdict = ("" if not result["complete"] else
                   f": solved (threshold {threshold:g})" if result["solved"]
                   else f": not solved (threshold {threshold:g})")
    print(describe(result, f"Final evaluation with {source}") + verdict, flush=True)
    return result
