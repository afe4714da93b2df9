"""Report 003's settings: `CarConfig`, the core's `Config` with the car report's own fields,
and its preset (appendix D)."""
from dataclasses import dataclass
from typing import ClassVar

from keras_dqn.config import Config, setting
from keras_dqn.errors import UserError

CAR_FRAME = 96  # CarRacing's state_pixels, fed as they are


@dataclass(frozen=True)
class CarConfig(Config):
    PLUGIN: ClassVar[str] = "car_racing"

    env_id: str = setting("CarRacing-v3",
        what="a CarRacing id (the continuous env behind the action table)")
    network: str = setting("car_cnn", choices=("car_cnn", "thesis_cnn", "mlp"), fixed=True,
        what="hidden layers: the report's (appendix C) or the core's")
    dropout: float = setting(0.0, minimum=0, below=1, fixed=True,
        what="dropout rate after car_cnn's dense layer (sessions 21-23)")
    car_actions: int = setting(5, choices=(5, 12), fixed=True,
        what="the action table of appendix B: 5 (selected) or 12 (all)")
    exploration: str = setting("gas", choices=("uniform", "gas"),
        what="random actions: uniform, or gas (gas actions weigh gas_weight)")
    gas_weight: float = setting(15.0, minimum=1,
        what="exploration=gas: a gas action's weight, the others' is 1")
    max_negative_rewards: int = setting(8, minimum=0,
        what="early stop after N consecutive negative rewards; 0 = off")
    early_stop_grace: int = setting(10, minimum=0,
        what="agent steps at an episode's start that the early stop ignores")
    early_stop_terminal: bool = setting(True,
        what="an early stop ends the target (else it is a truncation)")
    early_stop_in_eval: bool = setting(False, "evaluations play whole episodes unless this is set")
    reward_increment: float = setting(0.2, minimum=0,
        what="learn reward + increment * steps into the episode")
    reward_increment_on: str = setting("positive", choices=("positive", "all"),
        what="steps that earned a reward (positive) | all")
    skip_penalty: float = setting(0.0, minimum=0,
        what="learning only: the stored reward loses this on a step that skips tiles (a cut "
             "corner); the score and the test keep the env's")
    # "bar" is what a checkpoint saved before this setting existed was fed; the presets say "score"
    mask: str = setting("bar", choices=("bar", "score"), fixed=True,
        what="bar: the whole indicator bar black | score: only the score digits (the report's "
             "black square), the indicators kept")
    best_by: str = setting("avg100", choices=("avg100", "eval"),
        what="avg100: best.h5 by the 100-episode training average; eval: [mean]_best.h5")

    def _check_together(self):
        super()._check_together()
        if not self.env_id.startswith("CarRacing"):
            raise UserError(f"the car_racing report drives CarRacing (e.g. CarRacing-v3), "
                            f"not {self.env_id!r}")
        if self.frame_size != CAR_FRAME:
            raise UserError(f"frame_size={self.frame_size}: CarRacing's frames are "
                            f"{CAR_FRAME}x{CAR_FRAME} and are fed as they are; leave frame_size at "
                            f"{CAR_FRAME}")
        for name, unset in (("repeat_action_probability", None), ("frame_pool", 1)):
            if getattr(self, name) != unset:
                raise UserError(f"{name} is for ALE games, not CarRacing: set "
                                f"{name}={'none' if unset is None else unset}")


PRESET = CarConfig(
    hidden_units=(400,), l2_regularization=1e-6, optimizer="adam",
    learning_rate=0.001, lr_decay_rate=0.7, lr_decay_steps=200_000, loss="mse",
    epsilon=1.0, epsilon_min=0.05, epsilon_decay=0.95 / 100_000, epsilon_test=0.0,
    learn_start=1_000, memory_size=150_000, target_update_every=1_000, batch_size=64,
    discount_factor=0.95, train_every=1, frame_stack=3, frame_size=CAR_FRAME, clip_rewards=False,
    watchdog_steps=0, action_repeat=3, num_envs=2, eval_every=25_000, eval_episodes=5,
    eval_frames=None, plot_every=50, checkpoint_every=25_000, max_episodes=100_000, mask="score",
)
# Issue 15's tuned preset: the report's env, network, exploration and rewards, with Double and
# Dueling DQN, 3-step returns, a gradient step every 2 agent steps (so 400k steps fit a sitting
# on 2 cores), the learning rate halved every 50k training steps, and the best network kept by
# 10-episode evaluations (whole episodes) rather than by the early-stopped training average.
FAST = PRESET.replace(
    dueling=True, double_dqn=True, n_step=3, train_every=2, lr_decay_rate=0.5,
    lr_decay_steps=50_000, learner_thread=True, precision="auto", best_by="eval",
    eval_every=20_000, eval_episodes=10, max_steps=400_000,
)
PRESETS = {"car_racing": PRESET, "car_racing_fast": FAST}
NOTES = {"car_racing": "report 003: CarRacing-v3 from pixels, 5 actions, the report's small CNN",
         "car_racing_fast": "report 003 tuned (issue 15): Double + Dueling DQN, 3-step returns, "
                            "a gradient step every 2 steps, lr halved every 50k training steps, "
                            "best by evaluation, 400k steps"}
