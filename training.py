"""The thesis's main loop (chapter 5.4.5) and its `evaluate` (5.4.4), with logs and checkpoints.

One `Run` owns a run folder: `log.csv` (a row per episode), `checkpoint.h5` (+ replay),
`[mean]_best.h5`, the plots, `preprocessed.png` and TensorBoard scalars.
"""
import collections
import csv
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import checkpoint
import hooks
import plotting
from errors import SecondInterrupt, TrainingError

LOG_FIELDS = ["episode", "steps", "episode_steps", "score", "epsilon", "loss", "training_count",
              "avg100", "wall_time"]


class StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and stop; a second signal stops at once."""

    def __init__(self, doing="saving a checkpoint and stopping"):
        self.requested, self.doing = False, doing

    def install(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise SecondInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: {self.doing}", flush=True)


class Run:
    """The run folder and the counters that belong to the run rather than to the agent."""

    def __init__(self, run_dir, state=None):
        self.dir = Path(run_dir)
        state = state or {}
        self.episode = int(state.get("episode", 0))
        self.best_mean = float(state.get("best_mean", -math.inf))
        self.best_path = state.get("best_path")  # the best evaluation's checkpoint
        self.wall_offset = float(state.get("wall_time", 0.0))
        # an evaluation a stop cut short: the resumed run plays it first
        self.eval_pending = bool(state.get("eval_pending", False))
        self.started = time.time()
        self.scores = []
        self.writer = None

    @property
    def checkpoint_path(self):
        return self.dir / "checkpoint.h5"

    def wall_time(self):
        return self.wall_offset + time.time() - self.started

    def state(self):
        return {"episode": self.episode, "best_mean": self.best_mean,
                "best_path": self.best_path, "wall_time": self.wall_time(),
                "eval_pending": self.eval_pending}

    def open_log(self, step_count):
        """Continue log.csv: rows after the checkpoint's step (an interrupted tail) are dropped,
        by an atomic rewrite, so a kill at any moment leaves the old log or the new one."""
        path = self.dir / "log.csv"
        rows = plotting.read_log(path) if path.exists() else []
        torn = path.exists() and _torn_tail(path)
        whole = rows[:-1] if torn else rows  # a row cut off mid-write is not kept
        kept = [r for r in whole if None not in r.values() and all(r.get(k) for k in LOG_FIELDS)
                and int(r["steps"]) <= step_count]
        self.scores = [float(r["score"]) for r in kept]
        if not path.exists() or torn or len(kept) < len(rows):
            tmp = path.with_name("log.csv.partial")
            try:
                with open(tmp, "w", newline="") as handle:
                    writer = csv.DictWriter(handle, LOG_FIELDS)
                    writer.writeheader()
                    writer.writerows({k: r[k] for k in LOG_FIELDS} for r in kept)
                checkpoint.fsync_rename(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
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


def _torn_tail(path):
    """The file's last line has no newline: a write was cut off there."""
    with open(path, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        if handle.tell() == 0:
            return True
        handle.seek(-1, os.SEEK_END)
        return handle.read(1) != b"\n"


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
    """Play with epsilon_test: `episodes` whole games, or whole games until `frames` are used,
    counted as the thesis's `frame_counter` counts them (figure 5.43): one per reset and one per
    env step (an agent step, `frameskip` emulator frames). Returns mean, std, max, min (None when
    no game finished), the episodes played and their scores, and `complete`: False when a stop
    cut the test short, so its figures are not the test's result."""
    scores, used, cut = [], 0, False

    def budget_left():
        return (len(scores) < episodes) if episodes else (used < frames)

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
    return summarize(scores, complete=not (cut or budget_left()), episodes=episodes,
                     frames=frames)


def summarize(scores, complete, episodes=0, frames=0):
    """The test's figures over `scores`; `episodes` or `frames` is the budget it was given."""
    values = np.asarray(scores, dtype=np.float64)
    stats = ({name: float(getattr(values, name)()) for name in ("mean", "std", "max", "min")}
             if len(values) else dict.fromkeys(("mean", "std", "max", "min")))
    budget = {"requested_episodes": episodes} if episodes else {"requested_frames": frames}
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


def save_checkpoint(agent, run, config, path=None, with_replay=None, episode=None):
    with_replay = config.save_replay if with_replay is None else with_replay
    try:
        return checkpoint.save(path or run.checkpoint_path, agent, run.state(), with_replay,
                               episode)
    except OSError as error:
        print(f"checkpoint not written ({error}); the previous one is intact", file=sys.stderr)
        return None


def _evaluate_and_keep_best(agent, eval_env, config, run, stop):
    """The evaluation due at this step, seeded by the step. One cut short by a stop leaves the
    test RNG as it was and is marked pending, so a resumed run plays it whole."""
    env, pipeline = eval_env
    rng_state = agent.test_rng.bit_generator.state
    run.eval_pending = False
    print(f"Evaluating at step {agent.step_count:,}", flush=True)
    result = evaluate(agent, env, pipeline, config, config.eval_episodes, config.eval_frames,
                      stop, config.seed + agent.step_count)
    if not result["complete"]:  # cut short by a stop: played again, whole, on resume
        agent.test_rng.bit_generator.state = rng_state
        run.eval_pending = True
        return result
    print(describe(result, f"Evaluation at step {agent.step_count:,}"), flush=True)
    if not result["episodes"]:
        return result
    _scalars(run, config, agent.step_count, {"eval/mean": result["mean"]})
    if config.best_by == "eval":
        _keep_if_best(agent, run, config, result["mean"], f"{result['mean']:.1f}_best.h5")
    return result


def _keep_if_best(agent, run, config, value, name):
    """Save the network as run folder/`name` (no replay) when `value` beats the best so far;
    the best so far rises only once that file is written."""
    if value > run.best_mean:
        path = save_checkpoint(agent, run, config, run.dir / name, False)
        if path:
            run.best_mean, run.best_path = value, str(path)


def _keep_best_average(agent, run, config):
    """best_by=avg100 (report 003): best.h5 is the network with the best 100-episode training
    average so far, counted once 100 episodes are in."""
    if config.best_by == "avg100" and len(run.scores) >= 100:
        _keep_if_best(agent, run, config, float(np.mean(run.scores[-100:])), "best.h5")


def _plot(run, config):
    try:
        plotting.plot_run(run.dir)
        if config.env_adapter in hooks.RUN_PLOTS:
            hooks.RUN_PLOTS[config.env_adapter](run.dir)
    except (OSError, ValueError) as error:  # a plot must never stop training
        print(f"plot not written: {error}", file=sys.stderr)


def _progress(total):
    if not total or not sys.stdout.isatty():
        return None
    import keras
    return keras.utils.Progbar(total, unit_name="step")


class Episode:
    """One lane's episode in progress: its state, score and losses."""

    def __init__(self, state, lives):
        self.state, self.lives = state, lives
        self.score, self.steps, self.losses = 0.0, 0, []

    def snapshot(self, lanes):
        """This game (lane 0's) with its env and frame stack as (plain values, arrays) for a
        checkpoint, or None where the env's state cannot be captured."""
        env_state = lanes.snapshot()
        if env_state is None:
            return None
        env_values, env_arrays = env_state
        values = {"env": env_values, "score": self.score, "steps": self.steps,
                  "lives": int(self.lives)}
        arrays = {"state": np.asarray(self.state), "losses": np.asarray(self.losses, np.float64),
                  **{f"env.{name}": array for name, array in env_arrays.items()}}
        return values, arrays

    @classmethod
    def resumed(cls, lanes, saved):
        """The game `snapshot` saved, its env put back into lane 0; None if it does not fit."""
        values, arrays = saved
        env_arrays = {name[4:]: array for name, array in arrays.items()
                      if name.startswith("env.")}
        if not lanes.restore(values["env"], env_arrays):
            return None
        episode = cls(lanes.pipeline.resume(arrays["state"]), values["lives"])
        episode.score, episode.steps = float(values["score"]), int(values["steps"])
        episode.losses = arrays["losses"].tolist()
        return episode


def learn_reward(config, reward, episode_steps):
    """The reward stored for training: sign-clipped (thesis) and/or the report-003 increment
    `reward + reward_increment * steps into the episode`; the logged score never changes."""
    value = float(np.sign(reward)) if config.clip_rewards else float(reward)
    if config.reward_increment and (config.reward_increment_on == "all" or reward > 0):
        value += config.reward_increment * episode_steps
    return value


def _learn(agent, times):
    if not times:
        return []
    losses = agent.learn_burst(times)
    if not np.isfinite(losses).all():
        bad = float(losses[~np.isfinite(losses)][0])
        raise TrainingError(f"non-finite loss ({bad}) at step {agent.step_count:,}, "
                            f"training step {agent.training_count:,}; the last good "
                            f"checkpoint is kept (try a lower learning_rate)")
    return losses.tolist()


def _start_episode(run, lane_index, pipeline, observation, info):
    state, frame = pipeline.reset(observation)
    if lane_index == 0 and frame.dtype == np.uint8 and not (run.dir / "preprocessed.png").exists():
        Image.fromarray(frame).save(run.dir / "preprocessed.png")
    return Episode(state, (info or {}).get("lives", 0))


def _resume_games(agent, lanes, playing, saved):
    """Go on with the checkpoint's game in progress (`saved`) where it fits; lanes that start a
    new game instead close their open episode in the replay memory."""
    resumed = Episode.resumed(lanes, saved) if saved is not None else None
    if resumed is not None:
        playing[0] = resumed
    for i in range(len(playing)):
        if i > 0 or resumed is None:
            agent.memory.lane(i).abandon_episode()
    return resumed is not None


def train(agent, lanes, config, run, steps=0, episodes=0, eval_env=None, stop=None, seed=None,
          resume=None):
    """`_train`, with the run's log and TensorBoard writer closed however it ends (a training
    fault included), so no buffered scalar is lost."""
    try:
        return _train(agent, lanes, config, run, steps, episodes, eval_env, stop, seed, resume)
    finally:
        run.close()


def _train(agent, lanes, config, run, steps=0, episodes=0, eval_env=None, stop=None, seed=None,
           resume=None):
    """Train until `steps` more env steps or `episodes` more episodes (or max_episodes).
    `lanes` steps one env or several in parallel; every env step is one transition, counted
    by the epsilon schedule, the learning rule and the checkpoint and evaluation schedules.
    The gradient steps owed for one step of the envs run while the envs compute the next.
    `resume` is a checkpoint's game in progress (`Episode.snapshot`): a single env goes on with
    it, so a stopped and resumed run equals an uninterrupted one.
    Returns a summary dict. Checkpoints on schedule, at the end and when stopped."""
    stop = stop or StopFlag()
    run.open_log(agent.step_count)
    progbar = _progress(steps or episodes)
    done = {"steps": 0, "episodes": 0}
    last_eval = None
    meter = SpeedMeter(agent.step_count)

    def budget_left():
        if config.max_steps and agent.step_count >= config.max_steps:
            return False
        if steps:
            return done["steps"] < steps
        if episodes:
            return done["episodes"] < episodes
        return run.episode < config.max_episodes

    started = time.perf_counter()
    observations, infos = lanes.reset(seed=seed)
    playing = [_start_episode(run, i, pipeline, observation, info) for i, (pipeline, observation,
               info) in enumerate(zip(lanes.pipelines, observations, infos))]
    if _resume_games(agent, lanes, playing, resume):
        print(f"resumed the game in progress at its step {playing[0].steps}", flush=True)
    owed = 0  # gradient steps due, run while parallel envs step (a single env: at once)
    every = config.checkpoint_every
    next_checkpoint = (agent.step_count // every + 1) * every

    def checkpoint_now():
        learn_owed()  # a checkpoint never leaves gradient steps unaccounted
        return save_checkpoint(agent, run, config, episode=playing[0].snapshot(lanes))

    def learn_owed():
        nonlocal owed
        losses = _learn(agent, owed)
        owed = 0
        for episode in playing:
            episode.losses.extend(losses)

    if run.eval_pending:  # the evaluation a stop cut short, unless evaluations are off now
        run.eval_pending = False
        if eval_env and config.eval_every:
            last_eval = _evaluate_and_keep_best(agent, eval_env, config, run, stop)
    while budget_left() and not stop.requested:
        actions = agent.choose_actions([episode.state for episode in playing])
        lanes.step_async(actions)
        learn_owed()
        results = lanes.step_wait()
        for i, (episode, action, step) in enumerate(zip(playing, actions, results)):
            pipeline = lanes.pipelines[i]
            next_state, _ = pipeline.step(step.final_observation if step.ended else step.observation)
            episode.score += step.reward
            episode.steps += 1
            lost_life = config.life_loss_terminal and step.info.get("lives", episode.lives) < episode.lives
            episode.lives = step.info.get("lives", episode.lives)
            agent.store_transition(episode.state, action,
                                   learn_reward(config, step.reward, episode.steps), next_state,
                                   step.terminated or lost_life, step.truncated,
                                   episode_end=step.ended, lane=i)
            agent.update_epsilon()
            owed += agent.gradient_steps_due()
            if not lanes.parallel:
                learn_owed()
            episode.state = next_state
            done["steps"] += 1
            if config.eval_every and eval_env and agent.step_count % config.eval_every == 0:
                last_eval = _evaluate_and_keep_best(agent, eval_env, config, run, stop)
            if step.ended:
                run.episode += 1
                agent.episode_ended(run.episode)
                done["episodes"] += 1
                run.scores.append(episode.score)
                _log_episode(agent, run, config, episode, meter.rate(agent.step_count))
                _keep_best_average(agent, run, config)
                if progbar and episodes:
                    progbar.update(done["episodes"])
                if config.plot_every and run.episode % config.plot_every == 0:
                    _plot(run, config)
                playing[i] = _start_episode(run, i, pipeline, step.observation, step.reset_info)
        if agent.step_count >= next_checkpoint:  # between steps: every game can go on
            checkpoint_now()
            next_checkpoint = (agent.step_count // every + 1) * every
        if progbar and steps:
            progbar.update(min(done["steps"], steps))
    loop_seconds = time.perf_counter() - started
    # a budget or a stop mid-episode: the partial games are not logged (a resumed run goes on
    # with lane 0's where its env's state could be saved)
    path = checkpoint_now()
    if run.scores:
        _plot(run, config)
    return {"steps": agent.step_count, "episodes": run.episode, "training_count":
            agent.training_count, "epsilon": agent.epsilon, "checkpoint": str(path),
            "interrupted": stop.requested, "last_eval": last_eval, "best_path": run.best_path,
            "loop_seconds": loop_seconds,
            "replay_bytes_per_transition": agent.memory.nbytes / config.memory_size}


class SpeedMeter:
    """Env steps per second over the last `window` seconds (at least the last two readings),
    so consecutive episodes of a steady run print about the same rate."""

    def __init__(self, step, window=60.0, clock=time.perf_counter):
        self.window, self.clock = window, clock
        self.readings = collections.deque([(clock(), step)])

    def rate(self, step):
        now = self.clock()
        self.readings.append((now, step))
        while len(self.readings) > 2 and now - self.readings[1][0] >= self.window:
            self.readings.popleft()
        then, before = self.readings[0]
        return (step - before) / max(now - then, 1e-9)


def _log_episode(agent, run, config, episode, rate):
    score = episode.score
    avg100 = float(np.mean(run.scores[-100:]))
    loss = float(np.mean(episode.losses)) if episode.losses else float("nan")
    row = {"episode": run.episode, "steps": agent.step_count, "episode_steps": episode.steps,
           "score": score, "epsilon": round(agent.epsilon, 6), "loss": loss,
           "training_count": agent.training_count, "avg100": round(avg100, 3),
           "wall_time": round(run.wall_time(), 2)}
    run.log_episode(row)
    print(f"Eps: {run.episode} Training # {agent.training_count} Score: {score:g} "
          f"epsilon {agent.epsilon:.3f} steps/s {rate:.0f} avg100 {avg100:.1f}", flush=True)
    _scalars(run, config, agent.step_count, {"train/score": score, "train/epsilon": agent.epsilon,
                                             "train/loss": loss, "train/avg100": avg100})
