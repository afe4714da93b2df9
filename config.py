"""Settings of a run and the named presets.

Every constant of the thesis (figure 5.21 and chapter 5.4) is a field of `Config`, under the
thesis's own name where it has one. A preset is a `Config` with some fields changed; the command
line changes any field with `--set KEY=VALUE`. Nothing here imports TensorFlow.
"""
import dataclasses
import json
import math
from dataclasses import dataclass, field, fields

import hooks
from errors import UserError

VERSION = "0.1.0"


@dataclass
class Config:
    """One run's settings. Steps are environment steps (agent decisions) unless a name says
    otherwise; `target_update_every` counts training steps, as the thesis does."""

    env_id: str = "MsPacmanDeterministic-v4"  # thesis ENV_ID; an alias of ALE/MsPacman-v5
    # --- network (DeepQNetwork)
    network: str = "thesis_cnn"  # thesis_cnn | mlp | car_cnn (car_racing)
    hidden_units: tuple = (512,)  # dense layers after the convolutions (or of the MLP)
    dueling: bool = False  # value + advantage - mean(advantage) head
    initializer: str = "glorot"  # glorot (Keras) | torch: U(+-1/sqrt(fan_in)), kernel and bias
    learning_rate: float = 0.00025  # thesis ALPHA
    optimizer: str = "rmsprop"  # rmsprop | adam
    loss: str = "mse"  # mse | huber
    grad_clip_norm: float = 0.0  # 0 = off
    double_dqn: bool = False  # argmax from the online net, value from the target net
    operator: str = "max"  # max | mellowmax: the operator over next Q-values in the target
    mellowmax_omega: float = 10.0  # mellowmax: log(mean(exp(omega * q))) / omega
    target_network: bool = True  # False: targets from the online net (DeepMellow)
    normalize_inputs: bool = False  # a layer maps the env's observation bounds to [-1, 1]
    epochs: int = 1  # gradient steps on each sampled batch (thesis table 6.1, case B: 100)
    precision: str = "float32"  # float32 | mixed_bfloat16
    jit_compile: bool = False  # XLA for the training burst (faster for MLPs, slower for CNNs)
    l2_regularization: float = 0.0  # L2 factor on every kernel of the networks that use it
    dropout: float = 0.0  # dropout rate after the hidden dense layer (car_cnn)
    lr_decay_rate: float = 1.0  # ExponentialDecay: lr * rate ** (training_step / decay_steps)
    lr_decay_steps: int = 0  # 0 = a constant learning rate
    # --- agent
    discount_factor: float = 0.99  # thesis GAMMA
    batch_size: int = 32  # thesis BATCH_SIZE
    memory_size: int = 1024  # thesis MEMORY_SIZE (transitions)
    epsilon: float = 1.0  # thesis EPSILON, the starting value
    epsilon_decay: float = 9e-7  # thesis EPSILON_DECAY, subtracted every step
    epsilon_min: float = 0.1  # the thesis's floor in update_epsilon
    epsilon_test: float = 0.05  # choose_action(testing=True)
    learn_start: int = 200  # memory size before learning starts
    exploration: str = "uniform"  # how random actions are drawn: uniform | gas (car_racing)
    train_every: int = 4  # learn every N steps
    gradient_steps: int = 1  # gradient steps each time it learns; -1 = train_every of them
    n_step: int = 1  # n-step returns from the replay memory
    target_update_every: int = 500  # target syncs every N of target_update_unit
    target_update_unit: str = "training_steps"  # training_steps | env_steps | episodes
    # --- environment and preprocessing
    frame_stack: int = 4  # INPUT_DIMS[0]
    frame_size: int = 84  # IMG_SIZE
    crop_top: int = -1  # first kept row of the 210-row frame; -1 = the game's default
    crop_bottom: int = -1  # row after the last kept one; -1 = the game's default
    clip_rewards: bool = True  # the thesis clips rewards (sign) before storing them
    life_loss_terminal: bool = False  # a lost life ends the learning target, not the game
    watchdog_steps: int = 1000  # restart an episode whose frames stay unchanged this long
    env_adapter: str = "gym"  # gym | car_racing: what builds the env and its frame pipeline
    num_envs: int = 1  # envs stepped in parallel processes (Gymnasium AsyncVectorEnv) if > 1
    action_repeat: int = 1  # env frames per agent step, the action repeated (rewards summed)
    max_negative_rewards: int = 0  # early stop after N consecutive negative rewards; 0 = off
    early_stop_grace: int = 0  # agent steps at an episode's start that the early stop ignores
    early_stop_terminal: bool = True  # an early stop ends the target (else it is a truncation)
    early_stop_in_eval: bool = False  # evaluations play whole episodes unless this is set
    reward_increment: float = 0.0  # learn reward + increment * steps into the episode
    reward_increment_on: str = "positive"  # positive (steps that earned a reward) | all
    # --- car_racing (report 003)
    car_actions: int = 5  # the report's action table: 5 (selected) or 12 (all)
    gas_weight: float = 15.0  # exploration=gas: a gas action's weight, the others' is 1
    # --- schedule
    max_episodes: int = 50000  # thesis MAX_EPISODE; --steps / --episodes limit one invocation
    max_steps: int = 0  # the run's total env-step budget (0 = none), resumes included
    final_eval_episodes: int = 0  # test episodes (epsilon_test) when the budget is spent
    final_eval_best: bool = False  # play the final test with the best evaluation's weights
    eval_every: int = 10000  # steps between evaluations; 0 = never
    eval_episodes: int = 0  # episodes per evaluation; 0 = use eval_frames
    eval_frames: int = 140000  # the thesis's evaluation budget (figure 5.43)
    plot_every: int = 100  # episodes between plots; 0 = only at the end
    best_by: str = "eval"  # eval: [mean]_best.h5 per better evaluation; avg100: best.h5
    checkpoint_every: int = 10000  # steps between checkpoints
    save_replay: bool = True  # write the replay memory beside the checkpoint
    tensorboard: bool = True
    seed: int = -1  # -1 = draw one and record it
    deterministic: bool = False  # op determinism (slower): equal runs for equal seeds

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def to_json(self):
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UserError(f"checkpoint has settings this version does not know: {', '.join(unknown)}")
        for name in ("hidden_units",):
            if name in data:
                data[name] = tuple(data[name])
        return validate(cls(**data))


PRESETS = {
    # The thesis's constants (figure 5.21, chapter 5.4).
    "thesis": Config(),
    # Mnih et al. 2015 (Nature), on the modern v5 protocol.
    "nature": Config(
        env_id="ALE/MsPacman-v5", memory_size=1_000_000, learn_start=50_000, loss="huber",
        target_update_every=2_500, life_loss_terminal=True, eval_every=250_000,
        eval_episodes=30, checkpoint_every=100_000,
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
    fraction of the budget. The final test plays the best evaluation's weights (the zoo's
    best_model)."""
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
    # rest is tuned here until it solves MountainCar-v0 (mean >= -110 over 100 episodes) on
    # seeds 0-2: the zoo's MountainCar block plus 5-step returns, gamma 0.99, a 50k memory and
    # one gradient step per env step (8 every 8; each was needed for one seed or another), and
    # the best of 20-episode evaluations every 2,500 steps (played on a separate env, not
    # counted in the budget).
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
                             -1, 0.12, 0.1),
    "acrobot_zoo": _zoo("Acrobot-v1", 100_000, 6.3e-4, 128, 50_000, 0, 0.99, 250, 4, -1, 0.12,
                        0.1),
})

CHOICES = {
    "optimizer": ("rmsprop", "adam"),
    "loss": ("mse", "huber"),
    "precision": ("float32", "mixed_bfloat16"),
    "reward_increment_on": ("positive", "all"),
    "best_by": ("eval", "avg100"),
    "operator": ("max", "mellowmax"),
    "initializer": ("glorot", "torch"),
    "target_update_unit": ("training_steps", "env_steps", "episodes"),
}


def _registered_choices():
    """Choices that packages extend through `hooks` (read at validation time)."""
    return {"network": ("thesis_cnn", "mlp", *hooks.NETWORK_MODULES),
            "env_adapter": ("gym", *hooks.ENV_ADAPTERS),
            "exploration": tuple(hooks.EXPLORATION)}


POSITIVE = ("learning_rate", "batch_size", "memory_size", "train_every", "target_update_every",
            "frame_stack", "frame_size", "epochs", "checkpoint_every", "max_episodes", "num_envs",
            "action_repeat", "lr_decay_rate", "n_step", "mellowmax_omega")
NON_NEGATIVE = ("max_steps", "final_eval_episodes", "epsilon_decay", "learn_start",
                "watchdog_steps", "eval_every", "eval_episodes", "eval_frames", "plot_every",
                "grad_clip_norm", "l2_regularization",
                "lr_decay_steps", "max_negative_rewards", "early_stop_grace", "reward_increment")
UNIT_INTERVAL = ("discount_factor", "epsilon", "epsilon_min", "epsilon_test")
# The thesis CNN's 8x8/4, 4x4/2 and 3x3/1 convolutions need a frame of at least this size.
THESIS_CNN_MIN_FRAME = 36


def _parse_value(name, kind, text):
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
        raise UserError(f"--set {name}={text}: expected {kind.__name__}") from None


def apply_overrides(config, assignments):
    """`assignments` is a list of 'key=value' strings from --set."""
    types = {f.name: type(f.default) for f in fields(Config)}
    changes = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep:
            raise UserError(f"--set {item}: write KEY=VALUE, for example --set learning_rate=0.001")
        if name not in types:
            raise UserError(f"--set {name}: unknown setting; known: {', '.join(sorted(types))}")
        changes[name] = _parse_value(name, types[name], text)
    return validate(config.replace(**changes))


def validate(config):
    for item in fields(Config):
        value = getattr(config, item.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise UserError(f"{item.name}={value}: must be a finite number")
    for name, allowed in {**CHOICES, **_registered_choices()}.items():
        if getattr(config, name) not in allowed:
            raise UserError(f"{name}={getattr(config, name)}: choose one of {', '.join(allowed)}")
    for name in POSITIVE:
        if not getattr(config, name) > 0:
            raise UserError(f"{name}={getattr(config, name)}: must be greater than 0")
    for name in NON_NEGATIVE:
        if getattr(config, name) < 0:
            raise UserError(f"{name}={getattr(config, name)}: must not be negative")
    for name in UNIT_INTERVAL:
        if not 0 <= getattr(config, name) <= 1:
            raise UserError(f"{name}={getattr(config, name)}: must be between 0 and 1")
    if not config.hidden_units or min(config.hidden_units) <= 0:
        raise UserError(f"hidden_units={config.hidden_units}: give positive sizes, e.g. 256,256")
    if config.gradient_steps == 0 or config.gradient_steps < -1:
        raise UserError(f"gradient_steps={config.gradient_steps}: give a positive count or -1 "
                        f"(as many as train_every)")
    if config.operator == "mellowmax" and config.double_dqn:
        raise UserError("operator=mellowmax replaces the max that Double DQN splits; "
                        "set double_dqn=0 or operator=max")
    if config.car_actions not in (5, 12):
        raise UserError(f"car_actions={config.car_actions}: choose 5 or 12 (report 003, appendix B)")
    if config.gas_weight < 1:
        raise UserError(f"gas_weight={config.gas_weight}: must be at least 1 (1 = uniform)")
    if not 0 <= config.dropout < 1:
        raise UserError(f"dropout={config.dropout}: must be at least 0 and below 1")
    per_env = config.memory_size // config.num_envs
    if per_env <= config.frame_stack:
        raise UserError(f"memory_size={config.memory_size} leaves {per_env} transitions per env "
                        f"(num_envs={config.num_envs}), not more than frame_stack="
                        f"{config.frame_stack}: raise memory_size")
    if config.learn_start > config.memory_size:
        raise UserError(f"learn_start={config.learn_start} is larger than memory_size="
                        f"{config.memory_size}: learning would never start")
    if config.network == "thesis_cnn" and config.frame_size < THESIS_CNN_MIN_FRAME:
        raise UserError(f"frame_size={config.frame_size}: the thesis CNN needs frames of at "
                        f"least {THESIS_CNN_MIN_FRAME}x{THESIS_CNN_MIN_FRAME}")
    if config.batch_size > config.memory_size:
        raise UserError(f"batch_size={config.batch_size} is larger than memory_size={config.memory_size}")
    if config.eval_every and not (config.eval_episodes or config.eval_frames):
        raise UserError("eval_every is set but eval_episodes and eval_frames are both 0")
    return config


def preset(name):
    if name not in PRESETS:
        raise UserError(f"--config {name}: unknown preset; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
