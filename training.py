"""The thesis's main loop (chapter 5.4.5) and its `evaluate` (5.4.4), with logs and checkpoints.

One `Run` owns a run folder: `log.csv` (a row per episode), `checkpoint.h5` (+ replay),
`[mean]_best.h5`, the plots, `preprocessed.png` and TensorBoard scalars.
"""
import csv
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import checkpoint
import plotting

LOG_FIELDS = ["episode", "steps", "episode_steps", "score", "epsilon", "loss", "training_count",
              "avg100", "wall_time"]


class TrainingError(Exception):
    """Training cannot go on (a non-finite loss, say); the last good checkpoint is kept."""


class StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and stop; a second signal stops at once."""

    def __init__(self):
        self.requested = False

    def install(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: saving a checkpoint and stopping", flush=True)


class Run:
    """The run folder and the counters that belong to the run rather than to the agent."""

    def __init__(self, run_dir, state=None):
        self.dir = Path(run_dir)
        state = state or {}
        self.episode = int(state.get("episode", 0))
        self.best_mean = float(state.get("best_mean", -math.inf))
        self.wall_offset = float(state.get("wall_time", 0.0))
        self.started = time.time()
        self.scores = []
        self.writer = None

    @property
    def checkpoint_path(self):
        return self.dir / "checkpoint.h5"

    def wall_time(self):
        return self.wall_offset + time.time() - self.started

    def state(self):
        return {"episode": self.episode, "best_mean": self.best_mean, "wall_time": self.wall_time()}

    def open_log(self, step_count):
        """Continue log.csv: rows after the checkpoint's step (an interrupted tail) are dropped."""
        path = self.dir / "log.csv"
        rows = [r for r in plotting.read_log(path) if int(r["steps"]) <= step_count] \
            if path.exists() else []
        self.scores = [float(r["score"]) for r in rows]
        with open(path, "w", newline="") as handle:
            writer = csv.DictWriter(handle, LOG_FIELDS)
            writer.writeheader()
            writer.writerows({k: r[k] for k in LOG_FIELDS} for r in rows)
        self.log_file = open(path, "a", newline="")
        self.log = csv.DictWriter(self.log_file, LOG_FIELDS)

    def log_episode(self, row):
        self.log.writerow(row)
        self.log_file.flush()

    def close(self):
        if getattr(self, "log_file", None):
            self.log_file.close()
        if self.writer is not None:
            self.writer.close()


def _tensorboard(run, config):
    if not config.tensorboard or run.writer is not None:
        return run.writer
    import tensorflow as tf
    run.writer = tf.summary.create_file_writer(str(run.dir / "tensorboard"))
    return run.writer


def _scalars(run, config, step, values):
    writer = _tensorboard(run, config)
    if writer is None:
        return
    import tensorflow as tf
    with writer.as_default(step=step):
        for name, value in values.items():
            if value is not None and np.isfinite(value):
                tf.summary.scalar(name, value)


def evaluate(agent, env, pipeline, config, episodes=0, frames=0, stop=None, seed=None):
    """Play with epsilon_test: `episodes` games, or whole games until `frames` steps are used.
    Returns mean, std, max, min, episodes and the scores."""
    scores, used = [], 0
    while (len(scores) < episodes) if episodes else (used < frames):
        observation, _ = env.reset(seed=seed if not scores else None)
        state, _ = pipeline.reset(observation)
        score, done = 0.0, False
        while not done:
            observation, reward, terminated, truncated, _ = env.step(
                agent.choose_action(state, testing=True))
            state, _ = pipeline.step(observation)
            score += float(reward)
            used += 1
            done = terminated or truncated
            if stop is not None and stop.requested:
                break
        if stop is not None and stop.requested:
            break
        scores.append(score)
    values = np.asarray(scores) if scores else np.zeros(1)
    return {"mean": float(values.mean()), "std": float(values.std()), "max": float(values.max()),
            "min": float(values.min()), "episodes": len(scores), "scores": scores}


def save_checkpoint(agent, run, config, path=None, with_replay=None):
    with_replay = config.save_replay if with_replay is None else with_replay
    try:
        return checkpoint.save(path or run.checkpoint_path, agent, run.state(), with_replay)
    except OSError as error:
        print(f"checkpoint not written ({error}); the previous one is intact", file=sys.stderr)
        return None


def _evaluate_and_keep_best(agent, eval_env, config, run, stop, seed):
    env, pipeline = eval_env
    result = evaluate(agent, env, pipeline, config, config.eval_episodes, config.eval_frames,
                      stop, seed)
    if stop.requested or not result["episodes"]:
        return result
    print(f"Evaluation at step {agent.step_count:,}: {result['mean']:.1f} ± {result['std']:.1f} "
          f"over {result['episodes']} episodes (max {result['max']:g})", flush=True)
    _scalars(run, config, agent.step_count, {"eval/mean": result["mean"]})
    if result["mean"] > run.best_mean:
        run.best_mean = result["mean"]
        save_checkpoint(agent, run, config, run.dir / f"{result['mean']:.1f}_best.h5", False)
    return result


def _plot(run):
    try:
        plotting.plot_run(run.dir)
    except (OSError, ValueError) as error:  # a plot must never stop training
        print(f"plot not written: {error}", file=sys.stderr)


def _progress(total):
    if not total or not sys.stdout.isatty():
        return None
    import keras
    return keras.utils.Progbar(total, unit_name="step")


def train(agent, env, pipeline, config, run, steps=0, episodes=0, eval_env=None, stop=None,
          seed=None):
    """Train until `steps` more env steps or `episodes` more episodes (or max_episodes).
    Returns a summary dict. Checkpoints on schedule, at the end and when stopped."""
    stop = stop or StopFlag()
    run.open_log(agent.step_count)
    progbar = _progress(steps or episodes)
    done_steps = done_episodes = 0
    first_reset = seed
    last_eval = None
    tick, tick_steps = time.time(), 0

    def budget_left():
        if steps:
            return done_steps < steps
        if episodes:
            return done_episodes < episodes
        return run.episode < config.max_episodes

    while budget_left() and not stop.requested:
        observation, info = env.reset(seed=first_reset)
        first_reset = None
        state, frame = pipeline.reset(observation)
        if not (run.dir / "preprocessed.png").exists() and frame.dtype == np.uint8:
            Image.fromarray(frame).save(run.dir / "preprocessed.png")
        lives = info.get("lives", 0)
        score, losses, episode_steps, over = 0.0, [], 0, False
        while not over and budget_left() and not stop.requested:
            action = agent.choose_action(state)
            observation, reward, terminated, truncated, info = env.step(action)
            next_state, _ = pipeline.step(observation)
            score += float(reward)
            learn_reward = float(np.sign(reward)) if config.clip_rewards else float(reward)
            lost_life = config.life_loss_terminal and info.get("lives", lives) < lives
            lives = info.get("lives", lives)
            over = terminated or truncated
            agent.store_transition(state, action, learn_reward, next_state,
                                   terminated or lost_life, truncated, episode_end=over)
            agent.update_epsilon()
            if agent.ready_to_learn():
                loss = agent.learn()
                if not math.isfinite(loss):
                    raise TrainingError(f"non-finite loss ({loss}) at step {agent.step_count:,}, "
                                        f"training step {agent.training_count:,}; the last good "
                                        f"checkpoint is kept (try a lower learning_rate)")
                losses.append(loss)
            state = next_state
            episode_steps += 1
            done_steps += 1
            if config.eval_every and eval_env and agent.step_count % config.eval_every == 0:
                last_eval = _evaluate_and_keep_best(agent, eval_env, config, run, stop, seed)
            if agent.step_count % config.checkpoint_every == 0:
                save_checkpoint(agent, run, config)
            if progbar and steps:
                progbar.update(done_steps)
        if not over:
            break  # budget or stop mid-episode: the partial game is not logged
        run.episode += 1
        done_episodes += 1
        tick_steps += episode_steps
        run.scores.append(score)
        _log_episode(agent, run, config, score, losses, episode_steps, tick, tick_steps)
        if progbar and episodes:
            progbar.update(done_episodes)
        if config.plot_every and run.episode % config.plot_every == 0:
            _plot(run)
        if time.time() - tick > 30:
            tick, tick_steps = time.time(), 0
    path = save_checkpoint(agent, run, config)
    if run.scores:
        _plot(run)
    run.close()
    return {"steps": agent.step_count, "episodes": run.episode, "training_count":
            agent.training_count, "epsilon": agent.epsilon, "checkpoint": str(path),
            "interrupted": stop.requested, "last_eval": last_eval}


def _log_episode(agent, run, config, score, losses, episode_steps, tick, tick_steps):
    avg100 = float(np.mean(run.scores[-100:]))
    loss = float(np.mean(losses)) if losses else float("nan")
    rate = tick_steps / max(time.time() - tick, 1e-9)
    row = {"episode": run.episode, "steps": agent.step_count, "episode_steps": episode_steps,
           "score": score, "epsilon": round(agent.epsilon, 6), "loss": loss,
           "training_count": agent.training_count, "avg100": round(avg100, 3),
           "wall_time": round(run.wall_time(), 2)}
    run.log_episode(row)
    print(f"Eps: {run.episode} Training # {agent.training_count} Score: {score:g} "
          f"epsilon {agent.epsilon:.3f} steps/s {rate:.0f} avg100 {avg100:.1f}", flush=True)
    _scalars(run, config, agent.step_count, {"train/score": score, "train/epsilon": agent.epsilon,
                                             "train/loss": loss, "train/avg100": avg100})
