"""The DQN maths (keras_dqn/dqn.py), each formula against a hand computation."""
import keras
import numpy as np
import pytest
import tensorflow as tf

from keras_dqn import dqn

NEXT_Q = tf.constant([[3.0, 8.0, 1.0], [2.5, 4.0, 1.0]])  # the target net's Q(s', .)
ONLINE_NEXT_Q = tf.constant([[2.0, 3.0, 5.0], [1.0, 3.0, 3.0]])  # the online net's


def test_max_is_the_largest_next_q():
    assert dqn.next_value(NEXT_Q).numpy() == pytest.approx([8.0, 4.0])


def test_double_dqn_values_the_online_argmax_with_the_target_net():
    # online argmax: 2 and 1 (the first of a tie); the target net there: 1 and 4
    assert dqn.next_value(NEXT_Q, ONLINE_NEXT_Q).numpy() == pytest.approx([1.0, 4.0])


def test_mellowmax_is_a_log_mean_exp():
    values = dqn.next_value(NEXT_Q, operator="mellowmax", omega=2.0).numpy()
    by_hand = [np.log(np.mean(np.exp(2.0 * np.array(row)))) / 2.0 for row in NEXT_Q.numpy()]
    assert values == pytest.approx(by_hand, rel=1e-6)
    assert (values < NEXT_Q.numpy().max(axis=1)).all()  # a softened max


def test_the_target_bootstraps_with_gamma_to_the_k_unless_terminal():
    rewards, next_values = tf.constant([1.0, 2.71, -1.0]), tf.constant([8.0, 4.0, 5.0])
    discounts = tf.constant([0.9, 0.9 ** 3, 0.9])  # a 1-step, a 3-step return, a terminal
    terminals = tf.constant([0.0, 0.0, 1.0])
    y = dqn.td_target(rewards, discounts, terminals, next_values).numpy()
    assert y == pytest.approx([1 + 0.9 * 8, 2.71 + 0.729 * 4, -1.0])


def test_a_bfloat16_next_value_is_added_in_float32():
    y = dqn.td_target(tf.constant([0.0]), tf.constant([1.0]), tf.constant([0.0]),
                      tf.constant([5.0], tf.bfloat16))
    assert y.dtype == tf.float32


def test_the_chosen_q_is_each_samples_action():
    q = tf.constant([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], tf.bfloat16)
    chosen = dqn.chosen_q(q, tf.constant([2, 0]))
    assert chosen.dtype == tf.float32 and chosen.numpy() == pytest.approx([3.0, 4.0])


def test_losses_with_and_without_importance_weights():
    y, q = tf.constant([1.0, 4.0]), tf.constant([0.5, 1.0])  # errors 0.5 and 3
    assert float(dqn.td_loss(keras.losses.MeanSquaredError(), y, q)) == pytest.approx(
        (0.25 + 9.0) / 2)
    huber = (0.5 * 0.25 + (3.0 - 0.5)) / 2  # quadratic below 1, linear above
    assert float(dqn.td_loss(keras.losses.Huber(), y, q)) == pytest.approx(huber)
    weights = tf.constant([1.0, 0.5])
    assert float(dqn.td_loss(keras.losses.MeanSquaredError(), y, q, weights)) == pytest.approx(
        (0.25 + 0.5 * 9.0) / 2)
