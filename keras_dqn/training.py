"""The thesis's main loop (chapter 5.4.5, figures 5.46-5.50): act, step, store, learn, and at
a game's end log it and begin the next. Everything else a run does (evaluations, checkpoints,
plots, logs, progress) is a callback (callbacks.py) called from this loop.
"""
import signal
import time
from dataclasses import dataclass

import numpy as np
from PIL import Image

from keras_dqn import callbacks as callbacks_module
from keras_dqn import resume
from keras_dqn.errors import SecondInterrupt, check_losses
from keras_dqn.plugin import clipped_reward


class StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and stop; a second Ctrl-C (SIGINT) stops at
    once. A repeated SIGTERM does not: a supervisor and a dying parent may both send one."""

    def __init__(self, doing="saving a checkpoint and stopping"):
        self.requested, self.doing = False, doing

    def install(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            if signum == signal.SIGINT:
                raise SecondInterrupt
            return
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: {self.doing}", flush=True)


@dataclass
class Budget:
    """This invocation's share: `steps` more env steps or `episodes` more games (0: until
    the run's max_episodes), and never past the run's max_steps."""
    steps: int = 0
    episodes: int = 0

    @property
    def total(self):
        return self.steps or self.episodes

    def left(self, loop):
        config, agent = loop.config, loop.agent
        if config.max_steps is not None and agent.step_count >= config.max_steps:
            return False
        if self.steps:
            return loop.done_steps < self.steps
        if self.episodes:
            return loop.done_episodes < self.episodes
        return loop.run.episode < config.max_episodes


class Episode:
    """One env's episode in progress (a game, in the thesis's words): its frame stack, lives,
    score, steps and losses."""

    def __init__(self, pipeline, observation, info):
        self.pipeline = pipeline
        self.state, self.frame = pipeline.reset(observation)
        self.lives = (info or {}).get("lives", 0)
        self.score, self.steps, self.losses = 0.0, 0, []

    def record(self, step, life_loss_terminal):
        """Count `step`'s reward; whether it ends the learning target (a terminal step, or a
        lost life where that counts)."""
        lives = step.info.get("lives", self.lives)
        lost_life = life_loss_terminal and lives < self.lives
        self.score += step.reward
        self.steps += 1
        self.lives = lives
        return step.terminated or lost_life


class Loop:
    """The state of one training invocation, which callbacks read: the agent, envs, run,
    budget, the episodes in progress (one an env), the pending gradient steps, and whether an
    evaluation a stop cut short is due first."""

    def __init__(self, agent, envs, config, run, budget, callbacks, stop, learn_reward):
        self.agent, self.envs, self.config, self.run = agent, envs, config, run
        self.budget, self.callbacks, self.stop = budget, callbacks, stop
        self.learn_reward = learn_reward
        self.done_steps = self.done_episodes = self.pending_steps = 0
        self.episodes, self.eval_pending = [], False

    def play(self, seed=None, saved_game=None):
        """Train until the budget is spent or a stop is asked for; returns the summary."""
        agent, envs, config = self.agent, self.envs, self.config
        self.begin(seed, saved_game)
        started, cpu_started = time.perf_counter(), time.process_time()
        while self.budget.left(self) and not self.stop.requested:
            actions = agent.choose_actions([episode.state for episode in self.episodes])
            envs.step_async(actions)
            self.learn_pending()  # parallel envs: the pending gradient steps run while they step
            for index, (episode, action, step) in enumerate(zip(self.episodes, actions,
                                                                envs.step_wait())):
                next_state, _ = episode.pipeline.step(step.last_observation)
                terminal = episode.record(step, config.life_loss_terminal)
                reward = (self.learn_reward(config, step.reward, episode.steps)
                          - step.info.get("learn_penalty", 0.0))  # an env's learning-only cost
                agent.store_transition(episode.state, action, reward,
                                       next_state, terminal, step.truncated,
                                       episode_end=step.ended, lane=index)
                episode.state = next_state
                agent.count_step()
                self.pending_steps += agent.gradient_steps_due()
                if not envs.parallel:
                    self.learn_pending()
                self.done_steps += 1
                self.notify("on_step")
                if step.ended:
                    self.end_episode(index, episode, step)
            self.notify("between_steps")
        self.join_learner()
        # the episodes still in progress are not logged: env 0's goes on in a resumed run
        return self.finish(time.perf_counter() - started, time.process_time() - cpu_started)

    def begin(self, seed, saved_game):
        self.run.open_log(self.agent.step_count)
        observations, infos = self.envs.reset(seed=seed)
        self.episodes = [self.new_episode(index, observation, info)
                         for index, (observation, info) in enumerate(zip(observations, infos))]
        if resume.resume_games(self.agent, self.envs, self.episodes, saved_game):
            print(f"resumed the game in progress at its step {self.episodes[0].steps}", flush=True)
        self.eval_pending = resume.take_pending(self.run)  # played first, if evaluating
        self.notify("on_start")

    def new_episode(self, index, observation, info):
        episode = Episode(self.envs.pipelines[index], observation, info)
        first_frame = self.run.dir / "preprocessed.png"
        if index == 0 and episode.frame.dtype == np.uint8 and not first_frame.exists():
            Image.fromarray(episode.frame).save(first_frame)
        return episode

    def end_episode(self, index, episode, step):
        self.run.episode += 1
        self.done_episodes += 1
        self.run.scores.append(episode.score)
        self.agent.episode_ended(self.run.episode)
        self.notify("on_episode_end", episode)
        self.episodes[index] = self.new_episode(index, step.observation, step.reset_info)

    def learn_pending(self):
        """The pending gradient steps; their losses go to every episode in progress."""
        if not self.pending_steps:
            return
        losses = self.agent.learn(self.pending_steps)
        self.pending_steps = 0
        self.add_losses(losses)

    def join_learner(self):
        """The learner thread's burst in flight joined, its losses given to the episodes in
        progress (before a checkpoint saves them, an evaluation plays, or the loop ends)."""
        self.agent.wait()
        self.add_losses(self.agent.take_losses())

    def add_losses(self, losses):
        check_losses(losses, f"at step {self.agent.step_count:,}, training step "
                             f"{self.agent.training_count:,}")
        for episode in self.episodes:
            episode.losses.extend(losses.tolist())

    def notify(self, event, *args):
        for callback in self.callbacks:
            getattr(callback, event)(self, *args)

    def finish(self, loop_seconds, loop_cpu_seconds):
        """The callbacks' last words (the final checkpoint first), then the summary; the loop's
        CPU time is the process's, all its threads (cores in use = CPU / wall seconds)."""
        ended = {"last_eval": None}
        for callback in self.callbacks:
            ended.update(callback.on_end(self))
        agent = self.agent
        return {"steps": agent.step_count, "episodes": self.run.episode,
                "training_count": agent.training_count, "epsilon": agent.epsilon,
                "interrupted": self.stop.requested, "best_path": self.run.best_path,
                "loop_seconds": loop_seconds, "loop_cpu_seconds": loop_cpu_seconds,
                "replay_bytes_per_transition": agent.memory.nbytes / self.config.memory_size,
                **ended}


def train(agent, envs, config, run, *, steps=0, episodes=0, callbacks=None, stop=None,
          seed=None, saved_game=None, learn_reward=clipped_reward):
    """Train for `steps` more env steps or `episodes` more games (or until max_episodes).
    `envs` (a VectorEnv) steps one env or several in parallel; every env step is one transition,
    counted by the epsilon schedule, the learning rule and the checkpoint and evaluation
    schedules.
    `saved_game` is a checkpoint's game in progress: a single env goes on with it, so a stopped
    and resumed run equals an uninterrupted one. `callbacks` default to the core's standard
    ones without evaluations. The run's log and TensorBoard writer are closed however it
    ends (a training fault included). Returns a summary dict."""
    callbacks = callbacks_module.standard(config) if callbacks is None else callbacks
    loop = Loop(agent, envs, config, run, Budget(steps, episodes), callbacks,
                stop or StopFlag(), learn_reward)
    try:
        return loop.play(seed, saved_game)
    finally:
        run.close()
