"""What the training loop calls besides acting and learning, as SB3's callbacks or Dopamine's
runner do: the episode log, evaluations and the best weights, checkpoints, plots, progress.

A callback's methods are called with the `Loop` (training.py): `on_start` before the first
step, `on_step` after every env step, `on_episode_end` after a game ends, `between_steps` once
every lane has stepped (where every game can be saved), and `on_end` when the loop stops; the
dicts `on_end` returns go into the run's summary.
"""
import collections
import math
import sys
import time
from pathlib import Path

import numpy as np

from keras_dqn import checkpoint
from keras_dqn import plotting
from keras_dqn import resume
from keras_dqn import video
from keras_dqn.errors import UserError
from keras_dqn.evaluation import describe, evaluate


class Callback:
    def on_start(self, loop):
        pass

    def on_step(self, loop):
        pass

    def on_episode_end(self, loop, game):
        pass

    def between_steps(self, loop):
        pass

    def on_end(self, loop):
        return {}


def save_checkpoint(agent, run, config, path=None, with_replay=None, saved_game=None):
    """The agent and the run (and `saved_game`, the game in progress) to `path`,
    RUN/checkpoint.h5 by default; None, with the previous file intact, when the disk refuses."""
    with_replay = config.save_replay if with_replay is None else with_replay
    path = Path(path or run.checkpoint_path)
    agent.wait()
    try:
        return checkpoint.save(path, agent, run.state(), with_replay, saved_game)
    except OSError as error:
        kept = "the previous one is intact" if path.exists() else "there is no earlier one"
        print(f"{path.name} not written ({error.strerror or error}); {kept}", file=sys.stderr)
        return None


def keep_if_best(agent, run, config, value, name):
    """Save the network as RUN/`name` (no replay) when `value` beats the best so far; the
    best so far rises only once that file is written."""
    if value > run.best_mean:
        path = save_checkpoint(agent, run, config, run.dir / name, with_replay=False)
        if path:
            run.best_mean, run.best_path = value, str(path)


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


class EpisodeLog(Callback):
    """A log.csv row, a console line (the thesis's figure 5.51) and TensorBoard scalars for
    every finished game."""

    def on_start(self, loop):
        self.meter = SpeedMeter(loop.agent.step_count)

    def on_episode_end(self, loop, game):
        agent, run = loop.agent, loop.run
        avg100 = float(np.mean(run.scores[-100:]))
        loss = float(np.mean(game.losses)) if game.losses else float("nan")
        run.log_episode({
            "episode": run.episode, "steps": agent.step_count, "episode_steps": game.steps,
            "score": game.score, "epsilon": round(agent.epsilon, 6), "loss": loss,
            "training_count": agent.training_count, "avg100": round(avg100, 3),
            "wall_time": round(run.wall_time(), 2)})
        print(f"Eps: {run.episode} Training # {agent.training_count} Score: {game.score:g} "
              f"epsilon {agent.epsilon:.3f} steps/s {self.meter.rate(agent.step_count):.0f} "
              f"avg100 {avg100:.1f}", flush=True)
        run.scalars(agent.step_count, {"train/score": game.score, "train/epsilon": agent.epsilon,
                                       "train/loss": loss, "train/avg100": avg100})


class Evaluations(Callback):
    """Every `eval_every` steps, an evaluation seeded by the step (the thesis's, figure 5.49);
    with `keep_best`, the network of each better mean as RUN/[mean]_best.h5. One a stop cuts
    short is not a result: it is played again, whole, on resume (resume.py)."""

    def __init__(self, env, pipeline, keep_best=True):
        self.env, self.pipeline, self.keep_best = env, pipeline, keep_best
        self.last = None

    def on_start(self, loop):
        if loop.eval_pending:
            self.evaluate(loop)

    def on_step(self, loop):
        if loop.agent.step_count % loop.config.eval_every == 0:
            self.evaluate(loop)

    def evaluate(self, loop):
        loop.join_learner()
        agent, config = loop.agent, loop.config
        rng_state = agent.test_rng.bit_generator.state
        print(f"Evaluating at step {agent.step_count:,}", flush=True)
        result = evaluate(agent, self.env, self.pipeline, config.eval_episodes,
                          config.eval_frames, loop.stop, config.seed + agent.step_count)
        self.last = result
        if not result["complete"]:
            resume.cut_short(agent, loop.run, rng_state)
            return
        print(describe(result, f"Evaluation at step {agent.step_count:,}"), flush=True)
        if result["episodes"]:
            loop.run.scalars(agent.step_count, {"eval/mean": result["mean"]})
            if self.keep_best:
                keep_if_best(agent, loop.run, config, result["mean"],
                             f"{result['mean']:.1f}_best.h5")

    def on_end(self, loop):
        """The last evaluation, and the best one of the run (resumes included) when the best
        network is kept by evaluations (a plug-in may keep it by something else)."""
        best = loop.run.best_mean if self.keep_best and math.isfinite(loop.run.best_mean) else None
        return {"last_eval": self.last, "best_eval": best}


class Checkpoints(Callback):
    """RUN/checkpoint.h5 every `checkpoint_every` steps (between steps, so every game can go
    on), and when the loop stops, however it stops."""

    def on_start(self, loop):
        self.next = self._after(loop)

    def _after(self, loop):
        every = loop.config.checkpoint_every
        return (loop.agent.step_count // every + 1) * every

    def between_steps(self, loop):
        if loop.agent.step_count >= self.next:
            self.save(loop)
            self.next = self._after(loop)

    def save(self, loop):
        loop.learn_pending()  # a checkpoint never leaves gradient steps unaccounted
        loop.join_learner()  # nor a burst in flight (the learner thread's), nor its losses
        return save_checkpoint(loop.agent, loop.run, loop.config,
                               saved_game=resume.save_game(loop.episodes[0], loop.envs))

    def on_end(self, loop):
        saved = self.save(loop)
        return {"checkpoint": str(saved) if saved else None}


class Plots(Callback):
    """The thesis's plots (and a plug-in's `extra` ones) every `plot_every` episodes and at the
    end; a plot that fails is a line on stderr, never the end of a run."""

    def __init__(self, extra=()):
        self.extra = extra

    def on_episode_end(self, loop, game):
        if loop.config.plot_every and loop.run.episode % loop.config.plot_every == 0:
            self.draw(loop)

    def on_end(self, loop):
        if loop.run.scores:
            self.draw(loop)
        return {}

    def draw(self, loop):
        try:
            for plot in (plotting.plot_run, *self.extra):
                plot(loop.run.dir)
        except (OSError, ValueError, UserError) as error:
            print(f"plot not written: {error}", file=sys.stderr)


class Progress(Callback):
    """A Keras progress bar over this invocation's steps or episodes, on a terminal only."""

    def on_start(self, loop):
        self.bar = None
        if loop.budget.total and sys.stdout.isatty():
            import keras
            self.bar = keras.utils.Progbar(loop.budget.total, unit_name="step")

    def between_steps(self, loop):
        if self.bar and loop.budget.steps:
            self.bar.update(min(loop.done_steps, loop.budget.steps))

    def on_episode_end(self, loop, game):
        if self.bar and loop.budget.episodes:
            self.bar.update(loop.done_episodes)


class TrainingVideo(Callback):
    """Names lane 0's recorded game (held by video.EpisodeVideo) by its episode number: the
    file is held when lane 0's step comes back, and lane 0's game ends first in the loop."""

    def __init__(self, folder):
        self.folder = folder

    def on_start(self, loop):
        video.held_path(self.folder, "train").unlink(missing_ok=True)  # a kill's leftover

    def on_episode_end(self, loop, game):
        video.name_held(self.folder, "train", loop.run.episode)


def standard(config, eval_env=None, plots=()):
    """The core's callbacks for a run: checkpoints, the log, evaluations (when `eval_env`,
    (env, pipeline), is given and eval_every is set), plots and progress."""
    found = [Checkpoints(), EpisodeLog()]  # a checkpoint first: it never waits for a plot
    if eval_env is not None and config.eval_every:
        found.append(Evaluations(*eval_env))
    return found + [Plots(plots), Progress()]
