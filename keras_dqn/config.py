"""Settings of a run: `Config`, and the validation every source of a setting passes (a preset,
`--set`, a checkpoint).

Every constant of the thesis (figure 5.21 and chapter 5.4) is a field of `Config`, under the
thesis's own name where it has one. Each field is one `setting(default, what, limits)` call:
the one place its default, meaning and limits are written. `None` means "not set" where a
field is optional (a seed to draw, the game's own crop, ...). A plug-in extends
`Config` with its own fields (`car_racing.settings.CarConfig`). The presets are `presets.py`'s,
`--set` and `--show` `overrides.py`'s. Nothing here imports TensorFlow.
"""
import dataclasses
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
    PLUGIN: ClassVar[str] = "core"  # the plug-in whose pieces build the run (plugin.py)

    env_id: str = setting("MsPacmanDeterministic-v4", "thesis ENV_ID; an alias of ALE/MsPacman-v5")
    # --- network (DeepQNetwork)
    network: str = setting("thesis_cnn", "hidden layers", choices=("thesis_cnn", "mlp"), fixed=True)
    conv_padding: str = setting("valid", choices=("valid", "same"), fixed=True,
        what="the thesis CNN's convolutions: valid (Keras's and the thesis's) | same (Flax's "
             "default, so Dopamine's Nature CNN: 11x11x64 into the dense layer)")
    hidden_units: tuple = setting((512,), fixed=True,
        what="dense layers after the convolutions (or of the MLP)")
    dueling: bool = setting(False, "value + advantage - mean(advantage) head", fixed=True)
    initializer: str = setting("glorot", choices=("glorot", "torch"),
        what="glorot (Keras) | torch: U(+-1/sqrt(fan_in)), kernel and bias")
    learning_rate: float = setting(0.00025, "thesis ALPHA", above=0)
    optimizer: str = setting("rmsprop", choices=("rmsprop", "adam"), fixed=True,
        what="the thesis's RMSprop, or Adam")
    optimizer_epsilon: float = setting(1e-7, above=0,
        what="the optimizer's epsilon as Keras has it (Adam: the paper's epsilon-hat; RMSprop: "
             "under the root); DrQ(eps) runs Adam with 1.5e-4")
    rmsprop_rho: float = setting(0.9, above=0, below=1,
        what="RMSprop's decay of its mean squared gradient (and, centred, of its mean gradient): "
             "Keras's rho; DeepMind's DQN 0.95")
    rmsprop_centered: bool = setting(False, fixed=True,
        what="RMSprop divides by the root of the gradient's variance (its mean square less its "
             "squared mean), as DeepMind's DQN did, not of its mean square")
    loss: str = setting("mse", "the thesis's MSE, or Huber", choices=("mse", "huber"))
    grad_clip_norm: float = setting(0.0, "global gradient norm clip; 0 = off", minimum=0)
    double_dqn: bool = setting(False, "argmax from the online net, value from the target net")
    operator: str = setting("max", choices=("max", "mellowmax"),
        what="over next Q-values in the target: max | mellowmax")
    mellowmax_omega: float = setting(10.0, "mellowmax: log(mean(exp(omega * q))) / omega", above=0)
    target_network: bool = setting(True, "False: targets from the online net (DeepMellow)")
    normalize_inputs: bool = setting(False, fixed=True,
        what="a layer maps the env's observation bounds to [-1, 1]")
    learner_thread: bool = setting(False,
        what="train the pending gradient steps in a thread while the envs step and the agent acts "
             "on the weights before them (CPU runs, where it acts in NumPy); off under "
             "deterministic")
    augment: str = setting("none", choices=("none", "shift"),
        what="shift: each sampled s and s' moved by up to augment_pad pixels, edges repeated "
             "(DrQ)")
    augment_pad: int = setting(4, "augment=shift: the largest move in pixels", above=0)
    augment_intensity: float = setting(0.0, minimum=0, below=0.5,
        what="each sampled s and s' scaled by 1 + augment_intensity * clip(N(0, 1), -2, 2) "
             "(Schwarzer et al. 2021; Dopamine's DrQ: 0.05); 0 = off")
    reset_every: int = setting(0, minimum=0,
        what="training steps between resets of the last reset_layers layers and their optimizer "
             "moments (Nikishin et al. 2022); 0 = off")
    reset_layers: int = setting(1, above=0,
        what="layers a reset draws afresh, from the output back (the dueling head's two streams "
             "are one)")
    reset_shrink: float = setting(1.0, minimum=0, maximum=1,
        what="at a reset, every other layer's weights become reset_shrink * theirs + (1 - "
             "reset_shrink) * freshly drawn ones (shrink and perturb: Ash and Adams 2020; "
             "BBF: 0.5); 1 = kept")
    epochs: int = setting(1, above=0,
        what="gradient steps on each sampled batch (thesis table 6.1, case B: 100)")
    precision: str = setting("float32", choices=("float32", "mixed_bfloat16", "auto"),
        what="float32 | mixed_bfloat16 | auto: bfloat16 where the CPU (AMX, AVX512-BF16) or GPU "
             "has it")
    cpu_kernels: str = setting("auto", choices=("auto", "onednn", "eigen"),
        what="TensorFlow's CPU kernels, chosen before it is imported: onednn | eigen (its default "
             "on CPUs without AVX-512) | auto: onednn for the CNNs on x86 (faster there), "
             "TensorFlow's own choice for MLPs, elsewhere, or where TF_ENABLE_ONEDNN_OPTS is set")
    jit_compile: bool = setting(False,
        what="XLA for the training burst (faster for MLPs, slower for CNNs)")
    l2_regularization: float = setting(0.0, minimum=0,
        what="L2 factor on the Q head's kernel (and a report network's)")
    weight_decay: float = setting(0.0, minimum=0, below=1,
        what="decoupled weight decay: each update shrinks every weight by learning_rate * "
             "weight_decay of itself (AdamW: Loshchilov and Hutter 2019; BBF: 0.1); 0 = off")
    lr_decay_rate: float = setting(1.0, above=0,
        what="ExponentialDecay: lr * rate ** (training_step / decay_steps)")
    lr_decay_steps: int = setting(None, kind=int, above=0, optional=True,
        what="decay period in training steps; None = a constant rate")
    # --- agent
    discount_factor: float = setting(0.99, "thesis GAMMA", minimum=0, maximum=1)
    batch_size: int = setting(32, "thesis BATCH_SIZE", above=0)
    memory_size: int = setting(1024, "thesis MEMORY_SIZE (transitions)", above=0)
    epsilon: float = setting(1.0, "thesis EPSILON, the starting value", minimum=0, maximum=1)
    epsilon_decay: float = setting(9e-7, "thesis EPSILON_DECAY, subtracted every step", minimum=0)
    epsilon_min: float = setting(0.1, "the thesis's floor in update_epsilon", minimum=0, maximum=1)
    epsilon_warmup: int = setting(0, minimum=0,
        what="env steps epsilon holds its start value before it decays (Dopamine's warm-up: "
             "learn_start); 0 = decays from the first step, as the thesis's does")
    epsilon_test: float = setting(0.05, "choose_action(testing=True)", minimum=0, maximum=1)
    learn_start: int = setting(200, "transitions stored before learning starts", minimum=0)
    train_every: int = setting(4, "learn every N steps", above=0)
    gradient_steps: int = setting(1, kind=int, above=0, optional=True,
        what="gradient steps each time it learns; None = train_every of them")
    n_step: int = setting(1, "n-step returns from the replay memory", above=0)
    anneal_steps: int = setting(0, minimum=0,
        what="training steps over which the return's horizon falls from n_step to anneal_n_step "
             "and its discount rises from discount_factor to anneal_discount, exponentially, "
             "again from each multiple of reset_every (BBF: 10,000; 10 to 3, 0.97 to 0.997); "
             "0 = off")
    anneal_n_step: int = setting(3, above=0, what="anneal_steps: the horizon it ends at")
    anneal_discount: float = setting(0.997, minimum=0, below=1,
        what="anneal_steps: the discount it ends at")
    replay: str = setting("uniform", choices=("uniform", "prioritized"),
        what="uniform | prioritized: proportional prioritization (Schaul et al. 2016), one env")
    priority_alpha: float = setting(0.6, minimum=0,
        what="replay=prioritized: p = (|TD error| + priority_epsilon) ** alpha")
    priority_beta: float = setting(0.4, minimum=0, maximum=1,
        what="replay=prioritized: the importance-sampling exponent at the start, rising linearly "
             "to 1")
    priority_beta_steps: int = setting(None, kind=int, above=0, optional=True,
        what="env steps over which beta reaches 1; None = max_steps")
    priority_epsilon: float = setting(1e-6, above=0,
        what="replay=prioritized: added to |TD error|, so no transition's priority is 0")
    target_update_every: int = setting(500, above=0,
        what="the target syncs every N of target_update_unit")
    target_update_unit: str = setting(
        "training_steps", choices=("training_steps", "env_steps", "episodes"),
        what="what target_update_every counts")
    # --- environment and preprocessing
    frame_stack: int = setting(4, "INPUT_DIMS[0]", above=0, fixed=True)
    frame_size: int = setting(84, "IMG_SIZE", above=0, fixed=True)
    crop_top: int = setting(None, kind=int, minimum=0, optional=True, fixed=True,
        what="first kept row of the 210-row frame; None = the game's default")
    crop_bottom: int = setting(None, kind=int, above=0, optional=True, fixed=True,
        what="row after the last kept one; None = the game's default")
    clip_rewards: bool = setting(True, "the thesis clips rewards (sign) before storing them")
    life_loss_terminal: bool = setting(False, "a lost life ends the learning target, not the game")
    watchdog_steps: int = setting(1000, minimum=0,
        what="restart an episode whose frames stay unchanged this long; 0 = off")
    num_envs: int = setting(1, above=0,
        what="envs stepped in parallel processes (Gymnasium AsyncVectorEnv) if > 1")
    frame_pool: int = setting(1, above=0, fixed=True,
        what="ALE: each agent frame is the pixelwise max of the last N emulator frames of its "
             "frameskip (Nature DQN and Dopamine: 2; Ms. Pac-Man draws one of its 4 ghosts a "
             "frame)")
    repeat_action_probability: float = setting(
        None, kind=float, minimum=0, maximum=1, optional=True,
        what="ALE sticky actions; None = the env's own (0.25 for v5 ids)")
    action_repeat: int = setting(1, above=0,
        what="env frames per agent step, the action repeated (rewards summed)")
    # --- schedule
    max_episodes: int = setting(50000, above=0,
        what="thesis MAX_EPISODE; --steps / --episodes limit one invocation")
    max_steps: int = setting(None, kind=int, above=0, optional=True,
        what="the run's total env-step budget, resumes included; None = none")
    final_eval_episodes: int = setting(0, minimum=0,
        what="test episodes (epsilon_test) when the budget is spent")
    final_eval_best: bool = setting(False, "play the final test with the best evaluation's weights")
    eval_every: int = setting(10000, "steps between evaluations; 0 = never", minimum=0)
    eval_episodes: int = setting(None, kind=int, above=0, optional=True,
        what="episodes per evaluation; None = play eval_frames")
    eval_frames: int = setting(140000, kind=int, above=0, optional=True,
        what="the thesis's evaluation budget (figure 5.43), used when eval_episodes is None")
    video_every: int = setting(100, minimum=0,
        what="--video while training: record every Nth game of the first env, as "
             "RUN/videos/train-episode-K.mp4 (K its log.csv episode); 1 = every game, the "
             "thesis's Monitor; 0 = none")
    plot_every: int = setting(100, "episodes between plots; 0 = only at the end", minimum=0)
    checkpoint_every: int = setting(10000, "steps between checkpoints", above=0)
    save_replay: bool = setting(True, "write the replay memory beside the checkpoint")
    tensorboard: bool = setting(True, "scalars under RUN/tensorboard")
    seed: int = setting(None, kind=int, minimum=0, maximum=2 ** 32 - 1, optional=True,
        what="seed of networks, env and exploration; None = draw one and record it")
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
        return json.dumps({"report": self.PLUGIN, **dataclasses.asdict(self)}, sort_keys=True)

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        plugin = data.pop("report", "core")
        if plugin != cls.PLUGIN:
            raise UserError(f"settings of report {plugin!r}, not {cls.PLUGIN!r}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise UserError(f"checkpoint has settings this version does not know: "
                            f"{', '.join(unknown)}")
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
        if self.anneal_steps and self.anneal_n_step > self.n_step:
            raise UserError(f"anneal_n_step={self.anneal_n_step} is above n_step={self.n_step}, "
                            f"where the anneal starts: raise n_step (BBF: 10) or set "
                            f"anneal_n_step at most {self.n_step}")
        if self.anneal_steps and self.discount_factor >= 1:
            raise UserError(f"anneal_steps anneals 1 - discount_factor, which is 0 at "
                            f"discount_factor={self.discount_factor}: set it below 1")
        if self.learn_start > self.memory_size:
            raise UserError(f"learn_start={self.learn_start} is larger than memory_size="
                            f"{self.memory_size}: learning would never start")
        if self.network == "thesis_cnn" and self.frame_size < THESIS_CNN_MIN_FRAME:
            raise UserError(f"frame_size={self.frame_size}: the thesis CNN needs frames of at "
                            f"least {THESIS_CNN_MIN_FRAME}x{THESIS_CNN_MIN_FRAME}")
        if self.batch_size > self.memory_size:
            raise UserError(f"batch_size={self.batch_size} is larger than memory_size="
                            f"{self.memory_size}")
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
