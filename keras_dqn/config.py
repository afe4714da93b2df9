"""Settings of a run and the core's named presets.

Every constant of the thesis (figure 5.21 and chapter 5.4) is a field of `Config`, under the
thesis's own name where it has one. Each field is one `setting(default, what, limits)` line:
the one place its default, meaning and limits are written. `None` means "not set" where a
field is optional (a seed to draw, the game's own crop, ...). A report package extends
`Config` with its own fields (`car_racing.settings.CarConfig`). Nothing here imports TensorFlow.
"""
import dataclasses
import difflib
import json
import math
from dataclasses import dataclass, field, fields
from typing import ClassVar

from keras_dqn import __version__ as VERSION  # noqa: F401  (written into each checkpoint)
from keras_dqn.errors import UserError


def setting(default, what, *, kind=None, choices=None, minimum=None, above=None, maximum=None,
            below=None, optional=False, fixed=False):
    """A field of a settings class: its default, what it means, its limits (`minimum` <= value,
    `above` < value, value <= `maximum`, value < `below`, one of `choices`), whether `None` is
    allowed, and whether it is `fixed` once a checkpoint exists (it shapes the saved network or
    what it is fed)."""
    kind = kind or type(default)
    return field(default=default, metadata=dict(
        what=what, kind=kind, choices=choices, minimum=minimum, above=above, maximum=maximum,
        below=below, optional=optional, fixed=fixed))


@dataclass(frozen=True)
class Config:
    """One run's settings. Steps are environment steps (agent decisions) unless a name says
    otherwise; `target_update_every` counts training steps, as the thesis does."""
    REPORT: ClassVar[str] = "core"  # the report whose pieces build the run (see report.py)

    env_id: str = setting("MsPacmanDeterministic-v4", "thesis ENV_ID; an alias of ALE/MsPacman-v5")
    # --- network (DeepQNetwork)
    network: str = setting("thesis_cnn", "hidden layers", choices=("thesis_cnn", "mlp"), fixed=True)
    conv_padding: str = setting("valid", "the thesis CNN's convolutions: valid (Keras's and the thesis's) | same (Flax's default, so Dopamine's Nature CNN: 11x11x64 into the dense layer)", choices=("valid", "same"), fixed=True)
    hidden_units: tuple = setting((512,), "dense layers after the convolutions (or of the MLP)", fixed=True)
    dueling: bool = setting(False, "value + advantage - mean(advantage) head", fixed=True)
    initializer: str = setting("glorot", "glorot (Keras) | torch: U(+-1/sqrt(fan_in)), kernel and bias", choices=("glorot", "torch"))
    learning_rate: float = setting(0.00025, "thesis ALPHA", above=0)
    optimizer: str = setting("rmsprop", "the thesis's RMSprop, or Adam", choices=("rmsprop", "adam"), fixed=True)
    optimizer_epsilon: float = setting(1e-7, "the optimizer's epsilon as Keras has it (Adam: the paper's epsilon-hat; RMSprop: under the root); DrQ(eps) runs Adam with 1.5e-4", above=0)
    rmsprop_rho: float = setting(0.9, "RMSprop's decay of its mean squared gradient (and, centred, of its mean gradient): Keras's rho; DeepMind's DQN 0.95", above=0, below=1)
    rmsprop_centered: bool = setting(False, "RMSprop divides by the root of the gradient's variance (its mean square less its squared mean), as DeepMind's DQN did, not of its mean square", fixed=True)
    loss: str = setting("mse", "the thesis's MSE, or Huber", choices=("mse", "huber"))
    grad_clip_norm: float = setting(0.0, "global gradient norm clip; 0 = off", minimum=0)
    double_dqn: bool = setting(False, "argmax from the online net, value from the target net")
    operator: str = setting("max", "over next Q-values in the target: max | mellowmax", choices=("max", "mellowmax"))
    mellowmax_omega: float = setting(10.0, "mellowmax: log(mean(exp(omega * q))) / omega", above=0)
    target_network: bool = setting(True, "False: targets from the online net (DeepMellow)")
    normalize_inputs: bool = setting(False, "a layer maps the env's observation bounds to [-1, 1]", fixed=True)
    learner_thread: bool = setting(False, "train the owed gradient steps in a thread while the envs step and the agent acts on the weights before them (CPU runs, where it acts in NumPy); off under deterministic")
    augment: str = setting("none", "shift: each sampled s and s' moved by up to augment_pad pixels, edges repeated (DrQ)", choices=("none", "shift"))
    augment_pad: int = setting(4, "augment=shift: the largest move in pixels", above=0)
    reset_every: int = setting(0, "training steps between resets of the last reset_layers layers and their optimizer moments (Nikishin et al. 2022); 0 = off", minimum=0)
    reset_layers: int = setting(1, "layers a reset draws afresh, from the output back (the dueling head's two streams are one)", above=0)
    epochs: int = setting(1, "gradient steps on each sampled batch (thesis table 6.1, case B: 100)", above=0)
    precision: str = setting("float32", "float32 | mixed_bfloat16 | auto: bfloat16 where the CPU (AMX, AVX512-BF16) or GPU has it", choices=("float32", "mixed_bfloat16", "auto"))
    jit_compile: bool = setting(False, "XLA for the training burst (faster for MLPs, slower for CNNs)")
    l2_regularization: float = setting(0.0, "L2 factor on the Q head's kernel (and a report network's)", minimum=0)
    lr_decay_rate: float = setting(1.0, "ExponentialDecay: lr * rate ** (training_step / decay_steps)", above=0)
    lr_decay_steps: int = setting(None, "decay period in training steps; None = a constant rate", kind=int, above=0, optional=True)
    # --- agent
    discount_factor: float = setting(0.99, "thesis GAMMA", minimum=0, maximum=1)
    batch_size: int = setting(32, "thesis BATCH_SIZE", above=0)
    memory_size: int = setting(1024, "thesis MEMORY_SIZE (transitions)", above=0)
    epsilon: float = setting(1.0, "thesis EPSILON, the starting value", minimum=0, maximum=1)
    epsilon_decay: float = setting(9e-7, "thesis EPSILON_DECAY, subtracted every step", minimum=0)
    epsilon_min: float = setting(0.1, "the thesis's floor in update_epsilon", minimum=0, maximum=1)
    epsilon_test: float = setting(0.05, "choose_action(testing=True)", minimum=0, maximum=1)
    learn_start: int = setting(200, "transitions stored before learning starts", minimum=0)
    train_every: int = setting(4, "learn every N steps", above=0)
    gradient_steps: int = setting(1, "gradient steps each time it learns; None = train_every of them", kind=int, above=0, optional=True)
    n_step: int = setting(1, "n-step returns from the replay memory", above=0)
    replay: str = setting("uniform", "uniform | prioritized: proportional prioritization (Schaul et al. 2016), one env", choices=("uniform", "prioritized"))
    priority_alpha: float = setting(0.6, "replay=prioritized: p = (|TD error| + priority_epsilon) ** alpha", minimum=0)
    priority_beta: float = setting(0.4, "replay=prioritized: the importance-sampling exponent at the start, rising linearly to 1", minimum=0, maximum=1)
    priority_beta_steps: int = setting(None, "env steps over which beta reaches 1; None = max_steps", kind=int, above=0, optional=True)
    priority_epsilon: float = setting(1e-6, "replay=prioritized: added to |TD error|, so no transition's priority is 0", above=0)
    target_update_every: int = setting(500, "the target syncs every N of target_update_unit", above=0)
    target_update_unit: str = setting("training_steps", "what target_update_every counts", choices=("training_steps", "env_steps", "episodes"))
    # --- environment and preprocessing
    frame_stack: int = setting(4, "INPUT_DIMS[0]", above=0, fixed=True)
    frame_size: int = setting(84, "IMG_SIZE", above=0, fixed=True)
    crop_top: int = setting(None, "first kept row of the 210-row frame; None = the game's default", kind=int, minimum=0, optional=True, fixed=True)
    crop_bottom: int = setting(None, "row after the last kept one; None = the game's default", kind=int, above=0, optional=True, fixed=True)
    clip_rewards: bool = setting(True, "the thesis clips rewards (sign) before storing them")
    life_loss_terminal: bool = setting(False, "a lost life ends the learning target, not the game")
    watchdog_steps: int = setting(1000, "restart an episode whose frames stay unchanged this long; 0 = off", minimum=0)
    num_envs: int = setting(1, "envs stepped in parallel processes (Gymnasium AsyncVectorEnv) if > 1", above=0)
    frame_pool: int = setting(1, "ALE: each agent frame is the pixelwise max of the last N emulator frames of its frameskip (Nature DQN and Dopamine: 2; Ms. Pac-Man draws one of its 4 ghosts a frame)", above=0, fixed=True)
    repeat_action_probability: float = setting(None, "ALE sticky actions; None = the env's own (0.25 for v5 ids)", kind=float, minimum=0, maximum=1, optional=True)
    action_repeat: int = setting(1, "env frames per agent step, the action repeated (rewards summed)", above=0)
    # --- schedule
    max_episodes: int = setting(50000, "thesis MAX_EPISODE; --steps / --episodes limit one invocation", above=0)
    max_steps: int = setting(None, "the run's total env-step budget, resumes included; None = none", kind=int, above=0, optional=True)
    final_eval_episodes: int = setting(0, "test episodes (epsilon_test) when the budget is spent", minimum=0)
    final_eval_best: bool = setting(False, "play the final test with the best evaluation's weights")
    eval_every: int = setting(10000, "steps between evaluations; 0 = never", minimum=0)
    eval_episodes: int = setting(None, "episodes per evaluation; None = play eval_frames", kind=int, above=0, optional=True)
    eval_frames: int = setting(140000, "the thesis's evaluation budget (figure 5.43), used when eval_episodes is None", kind=int, above=0, optional=True)
    video_every: int = setting(100, "--video while training: record every Nth game of the first env, as RUN/videos/train-episode-K.mp4 (K its log.csv episode); 1 = every game, the thesis's Monitor; 0 = none", minimum=0)
    plot_every: int = setting(100, "episodes between plots; 0 = only at the end", minimum=0)
    checkpoint_every: int = setting(10000, "steps between checkpoints", above=0)
    save_replay: bool = setting(True, "write the replay memory beside the checkpoint")
    tensorboard: bool = setting(True, "scalars under RUN/tensorboard")
    seed: int = setting(None, "seed of networks, env and exploration; None = draw one and record it", kind=int, minimum=0, maximum=2 ** 32 - 1, optional=True)
    deterministic: bool = setting(False, "op determinism (slower): equal runs for equal seeds")

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def given(self, **values):
        """This config with the values that are not None (a constructor's given arguments)."""
        return self.replace(**{name: value for name, value in values.items() if value is not None})

    @property
    def input_dims(self):
        """The thesis's INPUT_DIMS: (frame_stack, frame_size, frame_size), or one frame."""
        frame = (self.frame_size, self.frame_size)
        return (self.frame_stack, *frame) if self.frame_stack > 1 else frame

    def to_json(self):
        return json.dumps({"report": self.REPORT, **dataclasses.asdict(self)}, sort_keys=True)

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        report = data.pop("report", "core")
        if report != cls.REPORT:
            raise UserError(f"settings of report {report!r}, not {cls.REPORT!r}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise UserError(f"checkpoint has settings this version does not know: {', '.join(unknown)}")
        for name, value in data.items():
            if known[name].metadata["kind"] is tuple and value is not None:
                data[name] = tuple(value)
        return cls(**data).validate()

    @classmethod
    def fixed_on_load(cls):
        """Settings a checkpoint fixes: they shape its network or what it is fed (a
        Normalization or Dropout layer has no weights, a crop changes the frames)."""
        return tuple(f.name for f in fields(cls) if f.metadata["fixed"])

    def validate(self):
        """This config, or a one-line UserError naming the first setting out of its limits."""
        for item in fields(self):
            _check_limits(item.name, getattr(self, item.name), item.metadata)
        self._check_together()
        return self

    def _check_together(self):
        """Limits that involve several settings."""
        if not self.hidden_units or min(self.hidden_units) <= 0:
            raise UserError(f"hidden_units={self.hidden_units}: give positive sizes, e.g. 256,256")
        if self.operator == "mellowmax" and self.double_dqn:
            raise UserError("operator=mellowmax replaces the max that Double DQN splits; "
                            "set double_dqn=0 or operator=max")
        per_env = self.memory_size // self.num_envs
        if per_env <= self.frame_stack:
            raise UserError(f"memory_size={self.memory_size} leaves {per_env} transitions per "
                            f"env (num_envs={self.num_envs}), not more than frame_stack="
                            f"{self.frame_stack}: raise memory_size")
        if self.n_step > per_env // 2:
            raise UserError(f"n_step={self.n_step}: each return sums n transitions of one env's "
                            f"replay, which holds {per_env} (memory_size={self.memory_size}, "
                            f"num_envs={self.num_envs}); keep n_step at most {per_env // 2}, or "
                            f"raise memory_size")
        if self.learn_start > self.memory_size:
            raise UserError(f"learn_start={self.learn_start} is larger than memory_size="
                            f"{self.memory_size}: learning would never start")
        if self.network == "thesis_cnn" and self.frame_size < THESIS_CNN_MIN_FRAME:
            raise UserError(f"frame_size={self.frame_size}: the thesis CNN needs frames of at "
                            f"least {THESIS_CNN_MIN_FRAME}x{THESIS_CNN_MIN_FRAME}")
        if self.batch_size > self.memory_size:
            raise UserError(f"batch_size={self.batch_size} is larger than memory_size={self.memory_size}")
        if self.replay == "prioritized" and self.num_envs > 1:
            raise UserError(f"replay=prioritized keeps one priority tree, for one env; this run "
                            f"has num_envs={self.num_envs}: set num_envs=1 or replay=uniform")
        if self.replay == "prioritized" and self.priority_beta_steps is None and \
                self.max_steps is None:
            raise UserError("replay=prioritized anneals beta to 1 over priority_beta_steps, "
                            "which defaults to max_steps, and neither is set: set one of them")
        if self.eval_every and self.eval_episodes is None and self.eval_frames is None:
            raise UserError("eval_every is set but eval_episodes and eval_frames are both none")

    @property
    def gradient_steps_each(self):
        """Gradient steps each time it learns (gradient_steps, or train_every of them)."""
        return self.train_every if self.gradient_steps is None else self.gradient_steps


# The thesis CNN's 8x8/4, 4x4/2 and 3x3/1 convolutions need a frame of at least this size.
THESIS_CNN_MIN_FRAME = 36


def _check_limits(name, value, limits):
    if value is None:
        if not limits["optional"]:
            raise UserError(f"{name}=none: this setting needs a value")
        return
    _check_kind(name, value, limits["kind"])
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{name}={value}: must be a finite number")
    if limits["choices"] is not None and value not in limits["choices"]:
        raise UserError(f"{name}={value}: choose one of {', '.join(map(str, limits['choices']))}")
    for key, fails, words in (("above", lambda v, b: v <= b, "must be greater than"),
                              ("minimum", lambda v, b: v < b, "must be at least"),
                              ("maximum", lambda v, b: v > b, "must be at most"),
                              ("below", lambda v, b: v >= b, "must be below")):
        bound = limits[key]
        if bound is not None and fails(value, bound):
            unset = ", or none" if limits["optional"] else ""
            shown = f"{bound:g}" if isinstance(bound, float) else f"{bound}"
            raise UserError(f"{name}={value}: {words} {shown}{unset}")


def _is_int(value):
    return isinstance(value, int) and not isinstance(value, bool)


def _check_kind(name, value, kind):
    """The setting's type, as a checkpoint's JSON may not give it: a bool is not an int, an
    int may stand for a float, a tuple holds ints."""
    ok = {int: _is_int, float: lambda v: _is_int(v) or isinstance(v, float),
          tuple: lambda v: isinstance(v, tuple) and all(map(_is_int, v))}.get(
        kind, lambda v: isinstance(v, kind))(value)
    if not ok:
        raise UserError(f"{name}={value!r}: expected {kind.__name__}")


PRESETS = {
    # The thesis's constants (figure 5.21, chapter 5.4).
    "thesis": Config(),
    # Mnih et al. 2015 (Nature), Extended Data Table 1, counted as DeepMind's code counts it:
    # in agent steps of 4 frames (the target every 10k of them, so 2,500 updates; eps 1 ->
    # 0.1 over 1M; learning from 50k), 50M frames in all; the whole screen, each frame the
    # max of the last 2 emulator frames; centred RMSProp, decay 0.95 for both averages,
    # 0.01 added under the root as Keras adds its epsilon, but to the moments of a gradient
    # summed over the 32 samples where Keras's Huber gives their mean: 0.01 / 32^2 here
    # (Dopamine: 1e-5). Not Nature's: v5's sticky actions instead of up to 30 no-op starts,
    # and eps decays from the first step, not from learning's start.
    "nature": Config(
        env_id="ALE/MsPacman-v5", memory_size=1_000_000, learn_start=50_000, loss="huber",
        rmsprop_rho=0.95, rmsprop_centered=True, optimizer_epsilon=0.01 / 32 ** 2,
        target_update_every=2_500, life_loss_terminal=True, frame_pool=2, crop_top=0,
        crop_bottom=210, max_steps=12_500_000, eval_every=250_000, eval_episodes=30,
        checkpoint_every=100_000, precision="auto", learner_thread=True,
    ),
    # Atari 100k (Kaiser et al. 2020): 100k agent steps (400k frames), then 100 test games.
    # DrQ(eps) (Kostrikov et al. 2021; Agarwal et al. 2021) as Dopamine's labs/atari_100k runs
    # it: Double + Dueling DQN, 10-step returns, a gradient step and a target sync every env
    # step, learning from 1,600 transitions, eps 1 -> 0.01 over 5,000 steps (0.001 testing),
    # Adam 1e-4 with eps 1.5e-4, the random shift, a lost life terminal, no sticky actions,
    # the whole screen; v5's cap of 108k frames (27k agent steps) ends a game. Beyond it: each
    # frame the max of all 4 emulator frames of its step (Dopamine pools 2, which shows Ms.
    # Pac-Man's agent 2 of its 4 ghosts; pooling 1 showed one), and Dopamine's 'same'-padded
    # Nature CNN (1,246.6 on seed 0 against 680.2 with 'valid': README, Atari 100k).
    "atari100k": Config(
        env_id="ALE/MsPacman-v5", repeat_action_probability=0.0, crop_top=0, crop_bottom=210,
        frame_pool=4, conv_padding="same",
        dueling=True, double_dqn=True, optimizer="adam", learning_rate=1e-4,
        optimizer_epsilon=1.5e-4, loss="huber", augment="shift", n_step=10, batch_size=32,
        memory_size=100_000, learn_start=1_600, train_every=1, target_update_every=1,
        epsilon_decay=0.99 / 5_000, epsilon_min=0.01, epsilon_test=0.001,
        life_loss_terminal=True, max_steps=100_000, final_eval_episodes=100, eval_every=0,
        checkpoint_every=50_000, plot_every=50, precision="auto", learner_thread=True,
    ),
    # A quick classic-control sanity run (tests, first contact with the tool).
    "cartpole": Config(
        env_id="CartPole-v1", network="mlp", hidden_units=(64, 64), optimizer="adam",
        learning_rate=1e-3, batch_size=64, memory_size=50_000, learn_start=1_000,
        epsilon_decay=0.95 / 10_000, epsilon_min=0.05, epsilon_test=0.0, train_every=1,
        target_update_every=250, frame_stack=1, clip_rewards=False, watchdog_steps=0,
        eval_every=0, eval_episodes=10, checkpoint_every=10_000, double_dqn=True,
        max_episodes=1_000,
    ),
}


def _classic(**changes):
    """Classic control: vector observations fed as they are, evaluated with epsilon 0."""
    base = dict(network="mlp", frame_stack=1, clip_rewards=False, watchdog_steps=0,
                epsilon_test=0.0, eval_every=10_000, eval_episodes=10, final_eval_episodes=100,
                checkpoint_every=50_000, plot_every=50, max_episodes=1_000_000,
                tensorboard=False, jit_compile=True)
    return Config(**{**base, **changes})


def _zoo(env_id, steps, learning_rate, batch_size, buffer_size, learning_starts, gamma,
         target_update_interval, train_freq, gradient_steps, exploration_fraction,
         exploration_final_eps):
    """rl-baselines3-zoo's DQN block (hyperparams/dqn.yml) under this project's names, with
    SB3's DQN defaults: MLP [256, 256] initialised as PyTorch does, Adam, Huber loss, gradient
    norm 10, no Double DQN, the target synced every N env steps, epsilon linear from 1 over a
    fraction of the budget. `gradient_steps` None is the zoo's -1 (as many as train_freq).
    The final test plays the best evaluation's weights (the zoo's best_model)."""
    return _classic(
        env_id=env_id, max_steps=steps, hidden_units=(256, 256), initializer="torch",
        final_eval_best=True, optimizer="adam",
        learning_rate=learning_rate, loss="huber", grad_clip_norm=10.0, batch_size=batch_size,
        memory_size=buffer_size, learn_start=learning_starts, discount_factor=gamma,
        target_update_every=target_update_interval, target_update_unit="env_steps",
        train_every=train_freq, gradient_steps=gradient_steps, epsilon=1.0,
        epsilon_decay=(1.0 - exploration_final_eps) / (exploration_fraction * steps),
        epsilon_min=exploration_final_eps, eval_every=5_000)


PRESETS.update({
    # Assignment 002: the 2-32-32-3 network (1,251 parameters), policy and target networks
    # with the target synced every N episodes, decaying epsilon, the best weights kept. The
    # rest is tuned until it solves MountainCar-v0 (mean >= -110 over 100 episodes) on seeds
    # 0-2: the zoo's block plus 5-step returns, gamma 0.99, a 50k memory, 8 gradient steps
    # every 8 env steps, and the best of 20-episode evaluations every 2,500 steps.
    "mountain_car": _classic(
        env_id="MountainCar-v0", max_steps=120_000, hidden_units=(32, 32), double_dqn=True,
        normalize_inputs=True, optimizer="adam", learning_rate=4e-3, loss="huber",
        grad_clip_norm=10.0, batch_size=128, memory_size=50_000, learn_start=1_000,
        discount_factor=0.99, n_step=5, target_update_every=3, target_update_unit="episodes",
        train_every=8, gradient_steps=8, epsilon_decay=0.93 / 24_000, epsilon_min=0.07,
        eval_every=2_500, eval_episodes=20, final_eval_best=True),
    "cartpole_zoo": _zoo("CartPole-v1", 50_000, 2.3e-3, 64, 100_000, 1_000, 0.99, 10, 256, 128,
                         0.16, 0.04),
    "mountain_car_zoo": _zoo("MountainCar-v0", 120_000, 4e-3, 128, 10_000, 1_000, 0.98, 600,
                             16, 8, 0.2, 0.07),
    "lunar_lander_zoo": _zoo("LunarLander-v3", 100_000, 6.3e-4, 128, 50_000, 0, 0.99, 250, 4,
                             None, 0.12, 0.1),
    "acrobot_zoo": _zoo("Acrobot-v1", 100_000, 6.3e-4, 128, 50_000, 0, 0.99, 250, 4, None,
                        0.12, 0.1),
})


# One line each for `main.py --help` (the README's preset table says more).
PRESET_NOTES = {
    "thesis": "the thesis's constants: DQN with replay on Ms. Pac-Man, RMSprop, MSE",
    "nature": "Mnih et al. 2015 (Nature) on Ms. Pac-Man v5: its table; sticky actions, no no-op starts",
    "atari100k": "Atari 100k: DrQ(eps) on Ms. Pac-Man (any ALE game with --env), 100k steps",
    "cartpole": "a quick CartPole-v1 run (tests, first contact)",
    "mountain_car": "assignment 002: the 2-32-32-3 Double DQN, tuned to solve MountainCar-v0",
    "cartpole_zoo": "rl-baselines3-zoo's DQN on CartPole-v1 (50k steps), SB3's defaults",
    "mountain_car_zoo": "rl-baselines3-zoo's DQN on MountainCar-v0 (120k steps)",
    "lunar_lander_zoo": "rl-baselines3-zoo's DQN on LunarLander-v3 (100k steps)",
    "acrobot_zoo": "rl-baselines3-zoo's DQN on Acrobot-v1 (100k steps)",
}


def _parse_value(name, kind, optional, text):
    if optional and text.lower() in ("none", "null"):
        return None
    try:
        if kind is bool:
            lowered = text.lower()
            if lowered in ("1", "true", "yes", "on"):
                return True
            if lowered in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if kind is tuple:
            return tuple(int(part) for part in text.split(",") if part.strip())
        if kind is int:
            return int(float(text)) if float(text).is_integer() else int(text)
        return kind(text)
    except ValueError:
        expected = kind.__name__ + (" or none" if optional else "")
        raise UserError(f"--set {name}={text}: expected {expected}") from None


def unknown_setting(flag, name, known):
    """The one-line error for a setting name that does not exist, with the closest names."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return UserError(f"{flag} {name}: unknown setting{hint} (`--config PRESET --show` "
                     f"lists every setting)")


def apply_overrides(config, assignments):
    """`assignments` is a list of 'key=value' strings from --set."""
    known = {f.name: f.metadata for f in fields(config)}
    changes = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep:
            raise UserError(f"--set {item}: write KEY=VALUE, for example --set learning_rate=0.001")
        if name not in known:
            raise unknown_setting("--set", name, known)
        changes[name] = _parse_value(name, known[name]["kind"], known[name]["optional"], text)
    return config.replace(**changes).validate()


def show(config, title):
    """Every setting of `config`, its value and what it means, one a line; `*` marks a value
    that differs from its report's defaults."""
    defaults = type(config)()
    rows = [(f.name, _shown(getattr(config, f.name)), f.metadata["what"],
             getattr(config, f.name) != getattr(defaults, f.name)) for f in fields(config)]
    width = max(len(name) for name, *_ in rows)
    value_width = min(24, max(len(value) for _, value, *_ in rows))
    lines = [f"{title}: every setting (change one with --set KEY=VALUE; * differs from the "
             f"defaults)"]
    lines += [f"{'*' if changed else ' '} {name:<{width}}  {value:<{value_width}}  {what}"
              for name, value, what, changed in rows]
    return "\n".join(lines)


def _shown(value):
    """A value as --set takes it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return repr(value) if isinstance(value, float) else str(value)


def preset(name):
    if name not in PRESETS:
        raise UserError(f"--config {name}: unknown preset; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


# Checkpoints of formats 1 and 2 (version 0.1) wrote every setting of every report into one
# flat Config, with -1/0 where a setting was not set; `upgrade_settings` reads them as now.
_LEGACY_UNSET = {"seed": -1, "crop_top": -1, "crop_bottom": -1, "gradient_steps": -1,
                 "eval_episodes": 0, "eval_frames": 0, "max_steps": 0, "lr_decay_steps": 0}
_LEGACY_CAR_DEFAULTS = {"car_actions": 5, "gas_weight": 15.0, "exploration": "uniform",
                        "best_by": "eval", "dropout": 0.0, "max_negative_rewards": 0,
                        "early_stop_grace": 0, "early_stop_terminal": True,
                        "early_stop_in_eval": False, "reward_increment": 0.0,
                        "reward_increment_on": "positive"}


def upgrade_settings(text):
    """A version-0.1 settings JSON as this version writes it: the report named, unset values
    None. A core run that changed a setting only a report has now cannot be read as core."""
    data = json.loads(text)
    if "report" in data:
        return text
    for name, unset in _LEGACY_UNSET.items():
        if data.get(name) == unset:
            data[name] = None
    data["report"] = "car_racing" if data.pop("env_adapter", "gym") == "car_racing" else "core"
    if data["report"] == "core":
        for name, default in _LEGACY_CAR_DEFAULTS.items():
            if name in data and data.pop(name) != default:
                raise UserError(f"setting {name} is the car_racing report's now; this core "
                                f"checkpoint changed it, so it cannot be resumed as it was")
    return json.dumps(data)
