"""The learner lever by lever: the CNN train step and the acting forward pass against the CPU's limit.

Prints the machine's dense 2048x2048 matmul rate in float32 and bfloat16, each network's FLOPs
per train step (counted from its layers: the online forward and backward, about 3 forwards,
plus the target's forward on the next states, and with Double DQN the online one), and for
each variant the median train step in ms with the fraction of the matmul limit it reaches;
then the batch-1 forward pass, compiled TensorFlow against the NumPy actor. Every variant runs
in a process of its own (precision and thread settings hold per process), the variants
alternating over `--rounds` rounds; medians of the rounds are printed.

    python bench/bench_learner.py --rounds 3
    python bench/bench_learner.py --profile "thesis CNN, mixed_bfloat16"   # where it goes
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# name: (network, precision, fused optimizer update, Double DQN, process environment)
VARIANTS = {
    "thesis CNN, float32, unfused update (before)": ("thesis", "float32", False, False, {}),
    "thesis CNN, float32": ("thesis", "float32", True, False, {}),
    "thesis CNN, mixed_bfloat16, unfused update": ("thesis", "mixed_bfloat16", False, False, {}),
    "thesis CNN, mixed_bfloat16": ("thesis", "mixed_bfloat16", True, False, {}),
    "thesis CNN, float32, first conv as space-to-depth + 2x2": ("s2d", "float32", True, False, {}),
    "thesis CNN, mixed_bfloat16, space-to-depth": ("s2d", "mixed_bfloat16", True, False, {}),
    "thesis CNN, float32, 1 inter-op thread": ("thesis", "float32", True, False,
                                               {"BENCH_INTER_OP": "1"}),
    "thesis CNN, float32, oneDNN fpmath bf16": ("thesis", "float32", True, False,
                                                {"ONEDNN_DEFAULT_FPMATH_MODE": "BF16"}),
    "thesis CNN, mixed_bfloat16, Double DQN": ("thesis", "mixed_bfloat16", True, True, {}),
    "atari100k (Double + Dueling, target = online), mixed_bfloat16, no shift":
        ("a100k", "mixed_bfloat16", True, True, {}),
    "atari100k, mixed_bfloat16, shift (gathers in XLA)": ("a100k_shift", "mixed_bfloat16", True,
                                                          True, {}),
    "atari100k, mixed_bfloat16, shift, nothing in XLA": ("a100k_shift", "mixed_bfloat16", False,
                                                         True, {}),
    "atari100k, float32, shift": ("a100k_shift", "float32", True, True, {}),
    "atari100k, float32, shift, 1 inter-op thread": ("a100k_shift", "float32", True, True,
                                                     {"BENCH_INTER_OP": "1"}),
    "atari100k, float32, shift, update and shift outside XLA": ("a100k_shift", "float32", False,
                                                                 True, {}),
    "car CNN (batch 64), float32": ("car", "float32", True, False, {}),
    "car CNN (batch 64), float32, tf.function binds NumPy arguments (before)":
        ("car", "float32", True, False, {"BENCH_POLY_CALL": "1"}),
    "cartpole MLP (64-64, batch 64), float32": ("mlp", "float32", True, True, {}),
    "cartpole MLP, float32, tf.function binds NumPy arguments (before)":
        ("mlp", "float32", True, True, {"BENCH_POLY_CALL": "1"}),
    # per gradient step of the preset's own burst: 128 minibatches in one XLA call
    "cartpole_zoo MLP (256-256, batch 64, bursts of 128), float32": ("zoo_mlp", "float32", True,
                                                                     False, {}),
    "cartpole_zoo MLP, float32, 1 intra-op thread": ("zoo_mlp", "float32", True, False,
                                                     {"BENCH_INTRA_OP": "1"}),
    "car CNN (batch 64), float32, transpose outside XLA (before)": ("car", "float32", True, False,
                                                                   {"BENCH_NO_XLA_PREFIX": "1"}),
    "thesis CNN, float32, transpose outside XLA (before)": ("thesis", "float32", True, False,
                                                            {"BENCH_NO_XLA_PREFIX": "1"}),
    "car CNN (batch 64), mixed_bfloat16": ("car", "mixed_bfloat16", True, False, {}),
    "car CNN (batch 64), float32, oneDNN off": ("car", "float32", True, False,
                                                {"TF_ENABLE_ONEDNN_OPTS": "0"}),
    "car CNN (batch 64), float32, oneDNN on": ("car", "float32", True, False,
                                               {"TF_ENABLE_ONEDNN_OPTS": "1"}),
    "thesis CNN, float32, oneDNN off": ("thesis", "float32", True, False,
                                        {"TF_ENABLE_ONEDNN_OPTS": "0"}),
    "thesis CNN, float32, oneDNN on": ("thesis", "float32", True, False,
                                       {"TF_ENABLE_ONEDNN_OPTS": "1"}),
}


def space_to_depth_cnn(inputs, config):
    """The thesis CNN with its 8x8/4 first convolution done as a 2x2/1 one over the 4x4 blocks
    of the frames (21x21x64): the same function, from standard Keras layers."""
    import keras
    from keras import layers
    channels, height, width = inputs.shape[1:]
    x = layers.Reshape((channels, height // 4, 4, width // 4, 4))(inputs)
    x = layers.Permute((2, 4, 3, 5, 1))(x)
    x = layers.Reshape((height // 4, width // 4, 16 * channels))(x)
    x = layers.Rescaling(1.0 / 255.0)(x)
    init = keras.initializers.VarianceScaling(scale=2.0)
    x = layers.Conv2D(32, 2, activation="relu", kernel_initializer=init)(x)
    for filters, kernel, stride in ((64, 4, 2), (64, 3, 1)):
        x = layers.Conv2D(filters, kernel, strides=stride, activation="relu",
                          kernel_initializer=init)(x)
    x = layers.Flatten()(x)
    for units in config.hidden_units:
        x = layers.Dense(units, activation="relu", kernel_initializer=init)(x)
    return x


def forward_flops(model):
    """Multiply-adds x 2 of one sample's forward pass through the convolutions and dense layers."""
    flops = 0
    for layer in model.layers:
        kind = type(layer).__name__
        if kind == "Conv2D":
            rows, cols, channels, filters = layer.kernel.shape
            out = layer.output.shape
            flops += 2 * out[1] * out[2] * filters * rows * cols * channels
        elif kind == "Dense":
            flops += 2 * layer.kernel.shape[0] * layer.kernel.shape[1]
    return flops


def build(network_name, precision, fused, double):
    from keras_dqn import car_racing
    from keras_dqn.car_racing.settings import PRESET as CAR
    from keras_dqn.presets import preset
    from keras_dqn.network import DeepQNetwork, StepOptions
    options = StepOptions(fuse_update=fused, xla_prefix=not os.environ.get("BENCH_NO_XLA_PREFIX"),
                          call_traced=not os.environ.get("BENCH_POLY_CALL"))
    if network_name.endswith("mlp"):
        config = preset("cartpole_zoo" if network_name == "zoo_mlp" else "cartpole").replace(
            precision=precision, seed=0)
        return DeepQNetwork(2, config=config, input_dimension=(4,), input_dtype="float32",
                            options=options)
    if network_name == "car":
        config = CAR.replace(precision=precision, seed=0)
        return DeepQNetwork(5, config=config, builders={"car_cnn": car_racing.car_cnn},
                            options=options)
    if network_name.startswith("a100k"):
        augment = "shift" if network_name.endswith("shift") else "none"
        config = preset("atari100k").replace(precision=precision, augment=augment, seed=0)
        return DeepQNetwork(9, config=config, options=options)
    config = preset("thesis").replace(precision=precision, double_dqn=double, seed=0)
    builders = {"thesis_cnn": space_to_depth_cnn} if network_name == "s2d" else None
    return DeepQNetwork(9, config=config, builders=builders, options=options)


def median_seconds(fn, calls, repeats=5):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls)
    return statistics.median(times)


def warmed(name):
    """The variant's network, a batch of random frames (as many minibatches as the preset's
    burst: `net.burst`), and 5 train calls taken (traced)."""
    import numpy as np

    from keras_dqn.batch import Batch
    from keras_dqn import building
    network_name, precision, fused, double, _ = VARIANTS[name]
    building.quiet_tensorflow()
    net = build(network_name, precision, fused, double)
    rng = np.random.default_rng(0)
    net.burst = net.config.gradient_steps if network_name == "zoo_mlp" else 1
    size = net.config.batch_size * net.burst
    states = rng.integers(0, 256, (2, size, *net.input_dimension))
    states = states.astype(net.input_dtype.as_numpy_dtype)
    batch = Batch.of((states[0], rng.integers(0, net.total_action, size),
                      rng.normal(size=size).astype(np.float32), states[1],
                      np.zeros(size, np.float32)), net.config.discount_factor)
    if net.config.augment == "shift":  # the discounts and the moves of s and s'
        batch = batch._replace(discounts=np.full(size, 0.99 ** 10, np.float32),
                               shifts=rng.integers(-4, 5, (size, 4)).astype(np.int32))
    for _ in range(5):
        net.train(batch, net.burst)
    return net, batch


def with_new_moves(batch, rng=__import__("numpy").random.default_rng(1)):
    """The batch with the shift's moves drawn afresh, as every training step draws them (a
    step whose cost depended on the draw would show here)."""
    if not batch.shifts.any():  # augment=none: no moves to draw
        return batch
    return batch._replace(shifts=rng.integers(-4, 5, batch.shifts.shape).astype(batch.shifts.dtype))


def start_tensorflow(name):
    """TensorFlow as the variant runs it: the variant's environment, then the kernels a run
    gets (cpu_kernels=auto) unless that environment names them, both set before TensorFlow is
    first imported (it reads them once), then its inter-op threads where the variant sets them."""
    from keras_dqn import building
    os.environ.update(VARIANTS[name][4])
    building.choose_cpu_kernels("auto", not VARIANTS[name][0].endswith("mlp"))
    import tensorflow as tf
    if os.environ.get("BENCH_INTER_OP"):
        tf.config.threading.set_inter_op_parallelism_threads(int(os.environ["BENCH_INTER_OP"]))
    if os.environ.get("BENCH_INTRA_OP"):
        tf.config.threading.set_intra_op_parallelism_threads(int(os.environ["BENCH_INTRA_OP"]))
    return tf


def child(name):
    start_tensorflow(name)
    net, batch = warmed(name)
    one, size = batch[0][:1], net.config.batch_size
    # online forward + backward (~3 forwards) + the target's (and Double DQN's online) on s';
    # a target synced every step is the online net, one forward on s'
    forwards = 5 if net.config.double_dqn and not net.target_is_online else 4
    step = median_seconds(lambda: net.train(with_new_moves(batch), net.burst), 20)
    result = {"train": step / net.burst,  # per gradient step
              "flops": forwards * size * forward_flops(net.model), "precision": net.precision}
    if os.environ.get("BENCH_TRAIN_ONLY"):
        return print(json.dumps(result))
    if net.actor is not None:
        net.predict(one)
        result["forward_numpy"] = median_seconds(lambda: net.predict(one), 200)
    net._forward(one)
    result["forward_tf"] = median_seconds(lambda: net._forward(one).numpy(), 200)
    print(json.dumps(result))


def needs_bfloat16(name):
    """Whether a variant trains in bfloat16 or asks oneDNN for it: without the CPU's bfloat16
    units the one is emulated (minutes a step) and the other a float32 row under its name."""
    _, precision, _, _, env = VARIANTS[name]
    return "bfloat16" in precision or env.get("ONEDNN_DEFAULT_FPMATH_MODE") == "BF16"


def profile(name, steps=20):
    """Where one train step's time goes: TensorFlow's profiler over `steps` steps, the kernel
    time of each op type per step (two threads run kernels side by side, so the sum exceeds the
    wall time)."""
    import collections
    import glob
    import tempfile
    tf = start_tensorflow(name)
    from keras_dqn.precision import has_bfloat16
    if needs_bfloat16(name) and not has_bfloat16():
        raise SystemExit(f"{name!r} needs bfloat16 units, which this CPU lacks: profile a "
                         f"float32 variant")
    from tensorflow.tsl.profiler.protobuf import xplane_pb2
    net, batch = warmed(name)
    folder = tempfile.mkdtemp()
    tf.profiler.experimental.start(folder)
    began = time.perf_counter()
    for _ in range(steps):
        net.train(batch, net.burst)
    steps *= net.burst  # per gradient step
    wall = (time.perf_counter() - began) / steps
    tf.profiler.experimental.stop()
    space = xplane_pb2.XSpace()
    with open(glob.glob(f"{folder}/**/*.xplane.pb", recursive=True)[0], "rb") as handle:
        space.ParseFromString(handle.read())
    kinds = collections.Counter()
    for plane in (p for p in space.planes if "host:CPU" in p.name):
        for line in plane.lines:
            for event in line.events:
                op = plane.event_metadata[event.metadata_id].name
                if "/" in op and ":" in op:  # a kernel of the compiled step: "scope/name:Type"
                    kinds[op.rsplit(":", 1)[1]] += event.duration_ps / 1e9 / steps
                elif op.startswith("CpuExecutable::Execute"):  # an XLA-compiled part
                    kinds["XLA: the optimizer update, the layers before the first conv"] += \
                        event.duration_ps / 1e9 / steps
    print(f"{name}: {1e3 * wall:.1f} ms per step (wall); kernel time per step by op type, "
          f"{sum(kinds.values()):.1f} ms in all:")
    for kind, ms in kinds.most_common(14):
        print(f"  {ms:6.2f} ms  {kind}")


def matmul_rates():
    """GFLOP/s of a dense 2048x2048 matmul in float32, and in bfloat16 where the CPU has
    bfloat16 units (without them TensorFlow emulates it, minutes a product); median of 20."""
    import tensorflow as tf

    from keras_dqn.precision import has_bfloat16
    n, rates = 2048, {"bfloat16": None}
    for dtype in ("float32", "bfloat16") if has_bfloat16() else ("float32",):
        a = tf.cast(tf.random.normal((n, n)), dtype)
        product = tf.function(lambda x: tf.matmul(x, x))
        product(a).numpy()
        rates[dtype] = 2 * n ** 3 / median_seconds(lambda: product(a).numpy(), 5, 4) / 1e9
    print(json.dumps(rates))


def run_child(*args, env=None):
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                         env={**os.environ, **(env or {})}, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--matmul", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--profile", metavar="VARIANT", help="where one variant's step goes")
    parser.add_argument("--only", metavar="TEXT", help="the variants whose name contains TEXT")
    parser.add_argument("--train-only", action="store_true",
                        help="time the train step alone, not the batch-1 forward passes")
    args = parser.parse_args()
    if args.train_only:
        os.environ["BENCH_TRAIN_ONLY"] = "1"
    if args.child:
        return child(args.child)
    if args.profile:
        return profile(args.profile)
    if args.matmul:
        return matmul_rates()
    chosen = [name for name in VARIANTS if args.only is None or args.only in name]
    rates, results = [], {name: [] for name in chosen}
    for round_ in range(args.rounds):
        rates.append(run_child("--matmul"))
        if rates[0]["bfloat16"] is None and round_ == 0:
            skipped = [name for name in chosen if needs_bfloat16(name)]
            if skipped:
                print(f"skipped, the CPU has no bfloat16 units: {'; '.join(skipped)}", flush=True)
            chosen = [name for name in chosen if name not in skipped]
            results = {name: results[name] for name in chosen}
            if not chosen:
                return print("no variant left to time")
        names = chosen if round_ % 2 == 0 else chosen[::-1]
        for name in names:
            results[name].append(run_child("--child", name, env=VARIANTS[name][4]))
        print(f"round {round_ + 1} done", flush=True)
    plugin(rates, results, args.rounds)


def plugin(rates, results, rounds):
    rate = {k: statistics.median(r[k] for r in rates) if rates[0][k] else None
            for k in ("float32", "bfloat16")}
    bfloat16 = f"{rate['bfloat16']:.0f} GFLOP/s" if rate["bfloat16"] else "no units for it"
    print(f"\ndense 2048^2 matmul: {rate['float32']:.0f} GFLOP/s float32, bfloat16 {bfloat16} "
          f"({os.cpu_count()} CPUs; medians of {rounds})")
    print("| variant | GFLOP per step | train step (ms) | at matmul rate (ms) | of the limit "
          "| forward, TF (ms) | forward, NumPy actor (ms) |")
    print("|---|---|---|---|---|---|---|")
    for name, runs in results.items():
        def med(key):
            values = [r[key] for r in runs if key in r]
            return statistics.median(values) if values else None
        flops, train = runs[0]["flops"], med("train")
        limit = flops / (1e9 * rate["bfloat16" if "bfloat16" in runs[0]["precision"]
                                    else "float32"])
        tf_forward, numpy_forward = med("forward_tf"), med("forward_numpy")
        shown = [f"{1e3 * f:.2f}" if f else "-" for f in (tf_forward, numpy_forward)]
        print(f"| {name} | {flops / 1e9:.2f} | {1e3 * train:.1f} | {1e3 * limit:.1f} | "
              f"{limit / train:.0%} | {shown[0]} | {shown[1]} |")


if __name__ == "__main__":
    main()
