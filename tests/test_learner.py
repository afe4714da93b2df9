"""The learner thread (learner.py): the same gradient steps as the sequential loop, networks
settled before anything reads them, errors raised in the loop, and never under deterministic
or on a GPU (the thread runs beside the NumPy actor, which is CPU-only)."""
import sys

import numpy as np
import pytest
import tensorflow as tf

from keras_dqn import callbacks, training
from keras_dqn.callbacks import save_checkpoint
from conftest import ROOT, make_agent, training_parts
from keras_dqn.presets import preset

sys.path.insert(0, str(ROOT / "bench"))  # fake_gpu's GPU listing

# On a GPU the agent acts through TensorFlow and trains in the loop: no thread to test there.
thread_only = pytest.mark.skipif(bool(tf.config.list_physical_devices("GPU")),
                                 reason="the learner thread runs beside the NumPy actor (CPU-only)")


def cartpole(**changes):
    return preset("cartpole").replace(hidden_units=(16,), memory_size=2_000, learn_start=100,
                                      train_every=4, seed=0, tensorboard=False, **changes)


class Losses(callbacks.Callback):
    """Every training step's loss, in order: each ended game's, then the game in progress's
    (the loop gives every loss to the games in progress, a thread's once its burst joins)."""

    def __init__(self):
        self.losses = []

    def on_episode_end(self, loop, game):
        self.losses.extend(game.losses)

    def on_end(self, loop):
        self.losses.extend(loop.episodes[0].losses)
        return {}


def trained(tmp_path, name, steps=600, **changes):
    config = cartpole(**changes)
    agent, envs, run = training_parts(config, tmp_path / name)
    losses = Losses()
    summary = training.train(agent, envs, config, run, steps=steps, seed=config.seed,
                             callbacks=[*callbacks.standard(config), losses])
    envs.close()
    return agent, {**summary, "losses": losses.losses}


@thread_only
def test_the_thread_trains_the_same_gradient_steps_and_settles_at_the_end(tmp_path):
    """With every action random (epsilon 1 throughout) what the agent acts on never changes
    what it does: both runs store the same transitions and draw the same minibatches, so the
    thread must train the same gradient steps, in the same order, on the same data, with the
    target synced at the same steps: the same losses and the same weights."""
    random = dict(epsilon_decay=0.0, epsilon_min=1.0, gradient_steps=2, target_update_every=20)
    sequential, alone = trained(tmp_path, "sequential", **random)
    threaded, summary = trained(tmp_path, "threaded", learner_thread=True, **random)
    assert sequential.learner is None and threaded.learner is not None
    assert threaded.training_count == sequential.training_count == ((600 - 100) // 4 + 1) * 2
    assert summary["training_count"] == threaded.training_count
    assert int(threaded.networks.optimizer.iterations) == threaded.training_count  # all ran
    assert threaded.learner.running is None  # joined when the loop ended
    assert len(summary["losses"]) == len(alone["losses"]) == threaded.training_count
    assert summary["losses"] == pytest.approx(alone["losses"], rel=1e-5, abs=1e-7)
    for mine, theirs in zip(threaded.networks.model.get_weights() +
                            threaded.networks.target_model.get_weights(),
                            sequential.networks.model.get_weights() +
                            sequential.networks.target_model.get_weights()):
        assert mine == pytest.approx(theirs, rel=1e-5, abs=1e-6)
    states = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    model = threaded.networks.model(states).numpy()
    assert threaded.networks.predict(states) == pytest.approx(model, rel=1e-5, abs=1e-5)
    fresh = make_agent(cartpole(learner_thread=True)).networks.model.get_weights()
    moved = [not np.allclose(a, b) for a, b in zip(threaded.networks.model.get_weights(), fresh)]
    assert all(moved)  # every weight trained (from the same seeded start)


@thread_only
def test_the_loop_joins_the_thread_when_it_ends_without_callbacks(tmp_path):
    config = cartpole(learner_thread=True)
    agent, envs, run = training_parts(config, tmp_path / "run")
    training.train(agent, envs, config, run, steps=300, callbacks=[])
    assert agent.learner.running is None and agent.training_count == (300 - 100) // 4 + 1


@thread_only  # on a GPU there is no thread to keep out
def test_deterministic_runs_never_use_the_thread():
    agent = make_agent(cartpole(learner_thread=True, deterministic=True))
    assert agent.learner is None


def test_a_machine_with_a_gpu_acts_through_tensorflow_and_trains_in_the_loop(monkeypatch):
    from fake_gpu import with_a_gpu
    monkeypatch.setattr(tf.config, "list_physical_devices",
                        with_a_gpu(tf.config.list_physical_devices))
    agent = make_agent(cartpole(learner_thread=True))
    assert agent.networks.actor is None and agent.learner is None
    fill(agent)
    before = agent.networks.model.get_weights()
    assert len(agent.learn(3)) == 3  # trained now, in the loop: a thread returns none yet
    assert not all(np.array_equal(a, b) for a, b in zip(before, agent.networks.model.get_weights()))
    states = np.random.default_rng(3).normal(size=(5, 4)).astype(np.float32)
    assert agent.networks.predict(states) == pytest.approx(agent.networks.model(states).numpy(),
                                                           rel=1e-5, abs=1e-5)


def fill(agent, count=200):
    rng = np.random.default_rng(1)
    for i in range(count):
        agent.store_transition(rng.normal(size=4).astype(np.float32), i % 2, 1.0,
                               rng.normal(size=4).astype(np.float32), i % 20 == 19)


@thread_only
def test_a_checkpoint_waits_for_the_burst_in_flight(tmp_path):
    from keras_dqn import checkpoint
    from keras_dqn.run_folder import Run
    config = cartpole(learner_thread=True, batch_size=32)
    agent = make_agent(config)
    fill(agent)
    agent.learn(50)  # a burst of 50 gradient steps, in flight
    (tmp_path / "run").mkdir()
    run = Run(tmp_path / "run", tensorboard=False)
    path = save_checkpoint(agent, run, config)
    assert agent.learner.running is None
    restored = make_agent(config)
    checkpoint.restore(path, restored, checkpoint.inspect(path)[0])
    for saved, live in zip(restored.networks.model.get_weights(),
                           agent.networks.model.get_weights()):
        assert np.array_equal(saved, live)
    assert restored.training_count == agent.training_count == 50
    assert len(agent.learn(1)) == 50  # the finished burst's losses come with the next call
    assert len(agent.learn(2)) == 1  # each burst joined before the next: none is lost
    agent.wait()
    assert len(agent.learner.take_losses()) == 2 and agent.training_count == 53


@thread_only
def test_an_error_in_the_thread_is_raised_where_the_loop_waits():
    agent = make_agent(cartpole(learner_thread=True))
    bad = (np.zeros((8, 3), np.float32), np.zeros(8), np.zeros(8), np.zeros((8, 3)), np.zeros(8))
    agent.learner.submit(bad, 1, 0)  # 3 state features for a network of 4
    with pytest.raises(tf.errors.InvalidArgumentError, match="incompatible"):
        agent.wait()
    assert agent.learner.running is None


@thread_only
def test_the_agent_acts_on_the_weights_from_before_the_burst_in_flight():
    agent = make_agent(cartpole(learner_thread=True, batch_size=32, learning_rate=0.01))
    fill(agent)
    states = np.random.default_rng(2).normal(size=(6, 4)).astype(np.float32)
    agent.networks.set_weights(make_agent(cartpole().replace(seed=5)).networks.model.get_weights())
    before = agent.networks.model(states).numpy()  # (Keras's forward: the actor stays stale)
    agent.learn(200)
    assert not agent.networks.actor.stale  # refreshed as the burst began, not during it
    assert agent.networks.predict(states) == pytest.approx(before, rel=1e-5, abs=1e-5)
    agent.wait()
    after = agent.networks.predict(states)
    assert not np.allclose(after, before)
    assert after == pytest.approx(agent.networks.model(states).numpy(), rel=1e-5, abs=1e-5)


@thread_only
def test_a_non_finite_loss_in_the_thread_is_raised_before_a_checkpoint_saves(tmp_path):
    from keras_dqn.errors import TrainingError
    from keras_dqn.run_folder import Run
    config = cartpole(learner_thread=True)
    agent = make_agent(config)
    states = np.zeros((8, 4), np.float32)
    inf = np.full(8, np.inf, np.float32)
    agent.learner.submit((states, np.zeros(8), inf, states, np.zeros(8)), 1, 0)
    (tmp_path / "run").mkdir()
    with pytest.raises(TrainingError, match="non-finite loss"):
        save_checkpoint(agent, Run(tmp_path / "run", tensorboard=False), config)
    assert not list((tmp_path / "run").glob("*.h5"))


@thread_only
def test_a_periodic_checkpoint_gives_the_burst_in_flight_its_losses_first(tmp_path):
    from keras_dqn.callbacks import Checkpoints
    from keras_dqn.plugin import clipped_reward
    config = cartpole(learner_thread=True)
    agent, envs, run = training_parts(config, tmp_path / "run")
    loop = training.Loop(agent, envs, config, run, training.Budget(steps=1), [],
                         training.StopFlag(), clipped_reward)
    loop.begin(0, None)
    fill(agent)
    agent.learn(5)  # in flight
    Checkpoints().save(loop)
    assert len(loop.episodes[0].losses) == 5  # in the game the checkpoint saves
    assert agent.learner.running is None and not agent.learner.finished
