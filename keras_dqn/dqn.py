"""The DQN maths, one function a formula: what a gradient step computes from a sampled batch.

The learner (`network.DeepQNetwork`) runs the networks and the optimizer and calls these, in
this order: `next_value` over the next states' Q-values, `td_target`, `chosen_q` of the
actions taken, and `td_loss` between them. Each takes and returns tensors and knows nothing
of Keras models, replay memories or settings objects.
"""
import tensorflow as tf


def next_value(next_q, online_next_q=None, operator="max", omega=10.0):
    """V(s') from the next state's Q-values `next_q` (the target network's, or the online
    net's where there is no separate target: DeepMellow):
    - max: max_a Q(s', a) (Mnih et al. 2015);
    - Double DQN, when `online_next_q` is given: Q(s', argmax_a Q_online(s', a)) (van Hasselt
      et al. 2016);
    - mellowmax: log(mean_a exp(omega Q(s', a))) / omega (Asadi and Littman 2017)."""
    if operator == "mellowmax":
        count = tf.math.log(tf.cast(tf.shape(next_q)[1], next_q.dtype))
        return (tf.reduce_logsumexp(omega * next_q, axis=1) - count) / omega
    if online_next_q is not None:
        best = tf.argmax(online_next_q, axis=1, output_type=tf.int32)
        return tf.gather(next_q, best, batch_dims=1)
    return tf.reduce_max(next_q, axis=1)


def td_target(rewards, discounts, terminals, next_values):
    """y = R + discount * (1 - terminal) * V(s'): R is the reward, or an n-step return whose
    discount is gamma^k for the k rewards it sums (Sutton 1988; Hessel et al. 2018)."""
    return rewards + discounts * (1.0 - terminals) * tf.cast(next_values, tf.float32)


def chosen_q(q, actions):
    """Q(s, a) of each sample's action, in float32 (the loss is float32 under mixed precision)."""
    return tf.cast(tf.gather(q, actions, batch_dims=1), tf.float32)


def td_loss(loss_fn, targets, q, weights=None):
    """The mean of loss_fn(y, Q(s, a)), Huber or squared error; with prioritized replay each
    sample's loss weighed by its importance-sampling weight (Schaul et al. 2016)."""
    if weights is None:
        return loss_fn(targets, q)
    return loss_fn(targets[:, None], q[:, None], sample_weight=weights)
