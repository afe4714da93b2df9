"""The core's named presets, each citing where its values come from: the thesis's constants,
Nature DQN, Atari 100k as DrQ(eps) runs it, and classic control (assignment 002 and
rl-baselines3-zoo's DQN blocks). A plug-in has its own (`car_racing/settings.py`)."""
from keras_dqn.config import Config
from keras_dqn.errors import UserError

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
    "nature": "Mnih et al. 2015 (Nature) on Ms. Pac-Man v5: its table; sticky actions, "
              "no no-op starts",
    "atari100k": "Atari 100k: DrQ(eps) on Ms. Pac-Man (any ALE game with --env), 100k steps",
    "cartpole": "a quick CartPole-v1 run (tests, first contact)",
    "mountain_car": "assignment 002: the 2-32-32-3 Double DQN, tuned to solve MountainCar-v0",
    "cartpole_zoo": "rl-baselines3-zoo's DQN on CartPole-v1 (50k steps), SB3's defaults",
    "mountain_car_zoo": "rl-baselines3-zoo's DQN on MountainCar-v0 (120k steps)",
    "lunar_lander_zoo": "rl-baselines3-zoo's DQN on LunarLander-v3 (100k steps)",
    "acrobot_zoo": "rl-baselines3-zoo's DQN on Acrobot-v1 (100k steps)",
}


def preset(name):
    if name not in PRESETS:
        raise UserError(f"--config {name}: unknown preset; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
