"""Issue 40, item 1: the learner and the loop against this machine's limit, in one run.

Prints the CPU and its flags; the best square-matmul rate (GFLOP/s) of each precision it offers
(TensorFlow float32, bfloat16 where has_bfloat16(); NumPy float32 beside them); then for each
preset the FLOPs of its train step counted from the model's layers, the measured train step and
the loop's agent steps/s (main.py in a subprocess), each as a fraction of the matmul limit.

    python bench/bench_limit.py --presets thesis --steps 300 --repeats 3
    python bench/bench_limit.py --onednn 1 --json    # last stdout line: JSON
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
COUNTED = ("counted: 2 FLOPs per multiply-add of Conv and Dense layers (2*out_h*out_w*k_h*k_w*"
           "in_c*out_c, 2*in*out); elementwise ops, pooling, the loss and the optimizer update "
           "not counted. Train step = batch * forward * (passes on s' + 3 * epochs): the "
           "target's on s', the online net's too with Double DQN or when the target is the "
           "online net; backward = 2 forwards of the online net on s. Loop of limit: at the "
           "config's gradient steps per agent step, over all --steps (the first learn_start "
           "train none); loop (done): the gradient steps main.py reports it took.")


def parse(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["thesis", "atari100k", "car_racing_fast"])
    parser.add_argument("--steps", type=int, default=300, help="agent steps of each loop run")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats of each matmul")
    parser.add_argument("--calls", type=int, default=20, help="timed train steps (median)")
    parser.add_argument("--learn-start", type=int, default=None,
                        help="the loop runs' learn_start (default: a tenth of --steps)")
    parser.add_argument("--onednn", choices=("auto", "0", "1"), default="auto",
                        help="TensorFlow's oneDNN kernels for the train steps and the loops, "
                             "one choice for all the presets; auto: what a run of a CNN preset "
                             "gets (cpu_kernels=auto: on for the CNNs on x86) if any is one")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="settings",
                        help="settings changed in every preset, its train step and its loop "
                             "alike (e.g. conv_padding=valid)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (the test)")
    parser.add_argument("--json", action="store_true", help="last stdout line: JSON")
    return parser.parse_args(argv)


def cpu_model():
    try:
        with open("/proc/cpuinfo") as info:
            return next(line.split(":", 1)[1].strip() for line in info
                        if line.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown"


def cpu_line():
    """(the CPU's line as every bench prints it, its model, its flags among FLAGS)."""
    from keras_dqn.precision import cpu_flags
    cpu, flags = cpu_model(), sorted(cpu_flags() & set(FLAGS))
    return (f"CPU: {cpu} ({os.cpu_count()} CPUs); flags: {' '.join(flags) or '-'} "
            f"(of {' '.join(FLAGS)})"), cpu, flags


def checked_configs(presets, settings, flag="--presets", refused=("cpu_kernels",)):
    """Each preset with --set's changes, validated; an unknown preset, a bad setting or one in
    `refused` (this bench's train steps take --onednn instead) is one line and exit 2, before
    anything is measured (main.py's --set messages name the setting; an unknown preset's is
    prefixed with `flag`)."""
    from keras_dqn.errors import UserError
    prefix = f"{flag}: "
    try:
        for name in presets:
            preset_config(name)
        prefix = ""
        if refusal := next((item for item in settings if item.split("=")[0] in refused), None):
            raise UserError(f"--set {refusal.split('=')[0]}: the train steps measured here "
                            f"take --onednn: give that instead")
        configs = [preset_config(name, settings) for name in presets]
        for config in configs:
            config.validate()
        return configs
    except UserError as error:
        print(f"error: {prefix}{error}", file=sys.stderr)
        sys.exit(2)


def best_gflops(product, n, repeats):
    """2 n^3 / the fastest of `repeats` timed calls, after one warm-up call."""
    product()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        product()
        times.append(time.perf_counter() - start)
    return 2 * n ** 3 / min(times) / 1e9


def matmul_rates(tf, sizes, repeats, bfloat16):
    """The best GFLOP/s over `sizes` of TensorFlow's matmul per precision, and NumPy's float32."""
    rates = {}
    dtypes = ("float32", "bfloat16") if bfloat16 else ("float32",)
    for n in sizes:
        for dtype in dtypes:
            a, b = (tf.cast(tf.random.uniform((n, n)), dtype) for _ in range(2))
            # reading one element waits for the product without copying all n^2 of it out
            gflops = best_gflops(lambda: tf.matmul(a, b)[0, 0].numpy(), n, repeats)
            rates[dtype] = max(rates.get(dtype, 0.0), gflops)
        x, y = np.random.default_rng(0).random((2, n, n), dtype=np.float32)
        rates["numpy_float32"] = max(rates.get("numpy_float32", 0.0),
                                     best_gflops(lambda: x @ y, n, repeats))
    return rates


def layer_flops(model):
    """(layer name, FLOPs per sample) of each Conv and Dense layer: 2 * kernel size * output
    positions, which is 2*out_h*out_w*k_h*k_w*in_c*out_c for Conv2D and 2*in*out for Dense."""
    from keras import layers
    counted = []
    for layer in model.layers:
        if isinstance(layer, (layers.Conv1D, layers.Conv2D, layers.Conv3D, layers.Dense)):
            positions = math.prod(layer.output.shape[1:-1])
            counted.append((layer.name, 2 * positions * math.prod(layer.kernel.shape)))
        elif layer.trainable_weights:  # a layer this counter does not know: refuse, not skip
            raise ValueError(f"cannot count the FLOPs of {layer.name} ({type(layer).__name__})")
    return counted


def step_flops(forward, config, target_is_online):
    """FLOPs of one train step (one minibatch, `epochs` gradient steps on it), as network.py's
    next_values and _gradient_steps compute it."""
    separate = config.target_network and not target_is_online
    next_passes = int(config.double_dqn or not separate) + int(separate)
    return config.batch_size * forward * (next_passes + 3 * config.epochs), next_passes


def preset_config(name, settings=()):
    """The preset, with --set's changes as main.py applies them."""
    from keras_dqn.car_racing.settings import PRESETS as CAR
    from keras_dqn.overrides import apply_overrides
    from keras_dqn.presets import preset
    return apply_overrides(CAR[name] if name in CAR else preset(name), list(settings))


def build(name, settings=()):
    """The preset's network: the car report's CNN, an MLP shaped by its Gymnasium env, or the
    thesis CNN with Ms. Pac-Man's 9 actions (ALE presets)."""
    from keras_dqn import car_racing
    from keras_dqn.network import DeepQNetwork
    config = preset_config(name, settings).replace(seed=0)
    if config.PLUGIN == "car_racing":
        return DeepQNetwork(config.car_actions, config=config,
                            builders={"car_cnn": car_racing.car_cnn})
    if config.network == "mlp":
        import gymnasium
        env = gymnasium.make(config.env_id)
        space = env.observation_space
        env.close()
        return DeepQNetwork(env.action_space.n, config=config, input_dimension=space.shape,
                            input_dtype="float32", observation_bounds=(space.low, space.high))
    return DeepQNetwork(9, config=config)


def train_seconds(net, calls):
    """Median seconds of `net.train` on one random batch, after 3 warm-up calls."""
    rng, size, shape = np.random.default_rng(0), net.config.batch_size, net.input_dimension
    dtype = net.input_dtype.as_numpy_dtype
    states = [rng.integers(0, 256, (size, *shape)).astype(dtype) for _ in range(2)]
    batch = (states[0], rng.integers(0, net.total_action, size).astype(np.int32),
             rng.random(size, np.float32), states[1], np.zeros(size, np.float32))
    times = []
    for call in range(3 + calls):
        start = time.perf_counter()
        net.train(batch)
        if call >= 3:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def loop_changes(config, args):
    """--set for a short loop run: no evaluations, plots, TensorBoard, final test or replay
    file; learn_start lowered to --learn-start, memory_size to at most 10,000."""
    wanted = args.steps // 10 if args.learn_start is None else args.learn_start
    learn_start = max(config.batch_size, min(config.learn_start, wanted))
    changes = {"learn_start": learn_start, "memory_size": min(config.memory_size, 10_000),
               "eval_every": 0, "plot_every": 0, "tensorboard": 0, "final_eval_episodes": 0,
               "save_replay": 0}
    if getattr(config, "best_by", None) == "eval":  # best by evaluation needs evaluations
        changes["best_by"] = "avg100"
    return changes


def loop_settings(config, args):
    """What a loop run changes: loop_changes, then --set's items, which win."""
    return {**loop_changes(config, args), **dict(item.split("=", 1) for item in args.settings)}


def run_loop(name, config, args, env=None):
    """(main.py's JSON summary, the --set changes) of `--steps` agent steps, or an error;
    `env`, main.py's environment (default: this process's)."""
    changes = loop_settings(config, args)
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, str(ROOT / "main.py"), "--config", name, "--steps",
                   str(args.steps), "--seed", "0", "--json", "--run-dir", f"{folder}/run",
                   "--set", *(f"{key}={value}" for key, value in changes.items())]
        done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=env)
    lines = done.stdout.strip().splitlines()
    if done.returncode or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"main.py exited {done.returncode}: {tail}"}, changes
    return json.loads(lines[-1]), changes


def measure(name, rates, args):
    """One preset's row: the counted FLOPs, the train step and the loop against the limit."""
    net = build(name, args.settings)
    config, forward = net.config, sum(flops for _, flops in layer_flops(net.model))
    flops, next_passes = step_flops(forward, config, net.target_is_online)
    rate = rates.get("bfloat16" if "bfloat16" in net.precision else "float32")
    seconds = train_seconds(net, args.calls)
    per_agent_step = flops * config.gradient_steps_each / config.train_every
    row = {"precision": net.precision, "forward_mflop_per_sample": forward / 1e6,
           "next_state_passes": next_passes, "step_gflop": flops / 1e9,
           "gradient_steps_per_agent_step": config.gradient_steps_each / config.train_every,
           "train_ms": 1e3 * seconds, "train_fraction": flops / (rate * 1e9) / seconds}
    summary, changes = run_loop(name, config, args)
    row["loop_changes"] = changes
    if "error" in summary:
        return {**row, "loop_error": summary["error"]}
    per_step = summary["loop_seconds"] / summary["steps"]
    row.update(loop_steps=summary["steps"], loop_seconds=summary["loop_seconds"],
               steps_per_s=1 / per_step, loop_fraction=per_agent_step / (rate * 1e9) / per_step)
    if "training_count" in summary:  # what the loop did, its steps before learn_start included
        done = summary["training_count"] * flops / (rate * 1e9)
        row.update(training_count=summary["training_count"],
                   loop_fraction_done=done / summary["loop_seconds"])
    return row


def print_table(rows):
    print("| preset | precision | fwd MFLOP/sample | s' passes | step GFLOP | train ms "
          "| of limit | agent steps/s | loop of limit | loop (done) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        value = lambda key, form: format(row[key], form) if key in row else "-"
        print(f"| {name} | {row['precision']} | {row['forward_mflop_per_sample']:.4g} | "
              f"{row['next_state_passes']} | {row['step_gflop']:.4g} | {row['train_ms']:.1f} | "
              f"{row['train_fraction']:.1%} | {value('steps_per_s', '.1f')} | "
              f"{value('loop_fraction', '.1%')} | {value('loop_fraction_done', '.1%')} |")
    for name, row in rows.items():
        print(f"{name} loop --set {' '.join(f'{k}={v}' for k, v in row['loop_changes'].items())}"
              + (f"; {row['training_count']} gradient steps" if "training_count" in row else "")
              + (f"; FAILED: {row['loop_error']}" if "loop_error" in row else ""))


def choose_kernels(onednn, presets, settings=()):
    """TF_ENABLE_ONEDNN_OPTS for the train steps measured here, read once when TensorFlow is
    imported; the loops (main.py, subprocesses) inherit it. auto: what a run of a CNN preset
    gets on this CPU (cpu_kernels=auto), if any of `presets` is one."""
    if onednn == "auto":
        from keras_dqn import building, plugin
        from keras_dqn.main import PLUGINS
        configs = [preset_config(name, settings) for name in presets]
        building.choose_cpu_kernels("auto", any(
            building.onednn_trains_faster(c, plugin.find(c.PLUGIN, PLUGINS)) for c in configs))
    else:
        os.environ["TF_ENABLE_ONEDNN_OPTS"] = onednn


def main(argv=None):
    args = parse(argv)
    checked_configs(args.presets, args.settings)
    choose_kernels(args.onednn, args.presets, args.settings)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    from keras_dqn.precision import cpu_kernels, has_bfloat16
    import tensorflow as tf
    line, cpu, flags = cpu_line()
    print(line)
    onednn = {"TF_ENABLE_ONEDNN_OPTS": os.environ.get("TF_ENABLE_ONEDNN_OPTS", "unset"),
              "kernels": cpu_kernels()}
    print(f"TF_ENABLE_ONEDNN_OPTS={onednn['TF_ENABLE_ONEDNN_OPTS']}: {onednn['kernels']} kernels")
    sizes = (128, 256) if args.quick else (1024, 2048)
    rates = matmul_rates(tf, sizes, args.repeats, has_bfloat16())
    print(f"best matmul {'/'.join(map(str, sizes))}^2 of {args.repeats}, GFLOP/s: "
          + ", ".join(f"{key} {value:.1f}" for key, value in rates.items()))
    print(COUNTED + (f" Every preset with --set {' '.join(args.settings)}."
                     if args.settings else ""))
    rows = {name: measure(name, rates, args) for name in args.presets}
    print_table(rows)
    if args.json:
        print(json.dumps({"cpu": cpu, "flags": flags, "onednn": onednn, "matmul_gflops": rates,
                          "presets": rows}))


if __name__ == "__main__":
    main()
