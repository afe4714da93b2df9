"""A sweep's trials: --grid parsed, the ranges drawn, every trial's settings checked as its run
would check them, all written once to SWEEP/sweep.json (what --resume reads back)."""
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from keras_dqn import environment
from keras_dqn import plugin as plugin_module
from keras_dqn.overrides import apply_overrides, unknown_setting
from keras_dqn.errors import UserError

FORMAT = 1
STATE = "sweep.json"
RANGE = re.compile(r"^(?:(log|int):)?([^.][^:]*?)\.\.([^:]+)$")
REDRAWS = 100  # draws of a configuration before --samples is refused as more than exist


@dataclass(frozen=True)
class Range:
    """A setting drawn at random for each configuration: uniform, log-uniform or integer."""
    kind: str  # "uniform" | "log" | "int"
    low: float
    high: float

    def draw(self, rng):
        if self.kind == "int":
            return str(int(rng.integers(self.low, self.high + 1)))
        if self.kind == "log":
            return format(math.exp(rng.uniform(math.log(self.low), math.log(self.high))), ".6g")
        return format(rng.uniform(self.low, self.high), ".6g")


def parse_grid(items, config):
    """{setting: [value texts] or Range} from --grid's KEY=... items."""
    known = {f.name: f.metadata for f in fields(config)}
    axes = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not text.strip():
            raise UserError(f"--grid {item}: write KEY=V1,V2 or KEY=log:A..B, for example "
                            f"--grid learning_rate=1e-3,5e-4")
        if name not in known:
            raise unknown_setting("--grid", name, known)
        if name == "seed":
            raise UserError("--grid seed: give --seeds N (and --seed FIRST) instead")
        if name in axes:
            raise UserError(f"--grid {name}: given twice; list its values once, KEY=V1,V2")
        kind = known[name]["kind"]
        found = RANGE.match(text)
        if found:
            axes[name] = parse_range(name, kind, *found.groups())
            continue
        values = [part.strip() for part in text.split("/" if kind is tuple else ",")]
        if not all(values) or len(set(values)) != len(values):
            raise UserError(f"--grid {item}: each value once, none empty")
        axes[name] = values
    return axes


def parse_range(name, kind, how, low, high):
    how = how or "uniform"
    wanted = int if how == "int" else float
    if kind is not wanted:
        use = "int:A..B" if kind is int else "A..B or log:A..B" if kind is float else "a list"
        words = {"int": "an integer", "log": "a log", "uniform": "a uniform"}[how]
        raise UserError(f"--grid {name}: {words} range does not fit this {kind.__name__} "
                        f"setting; give {use}")
    try:
        low, high = wanted(low), wanted(high)
    except ValueError:
        raise UserError(f"--grid {name}={low}..{high}: the ends must be "
                        f"{'integers' if wanted is int else 'numbers'}") from None
    if not low < high or (how == "log" and low <= 0):
        raise UserError(f"--grid {name}: a range needs low < high"
                        + (" and low > 0 (log)" if how == "log" else ""))
    return Range(how, low, high)


def configurations(axes, samples, rng):
    """The configurations to try, each {setting: value text}, each once: the lists crossed,
    and with --samples N, N draws of the ranges for each point of that grid."""
    lists = {name: values for name, values in axes.items() if isinstance(values, list)}
    ranges = {name: value for name, value in axes.items() if isinstance(value, Range)}
    if ranges and not samples:
        raise UserError(f"--grid {', '.join(ranges)}: a range is drawn at random; give "
                        f"--samples N (how many configurations to draw)")
    if samples and not ranges:
        raise UserError("--samples N draws the ranges of --grid (KEY=log:A..B), and it has none")
    grid = [dict(zip(lists, point)) for point in itertools.product(*lists.values())]
    found = []
    for point in grid * (samples or 1):
        for _ in range(REDRAWS):
            drawn = {**point, **{name: value.draw(rng) for name, value in ranges.items()}}
            if drawn not in found:
                break
        else:
            raise UserError(f"--samples {samples}: the ranges of --grid hold fewer distinct "
                            f"configurations; lower --samples")
        found.append(drawn)
    return found


def label(params):
    return ",".join(f"{name}={value}" for name, value in params.items()) or "preset"


def folder_name(index, params, seed):
    text = re.sub(r"[^A-Za-z0-9._=,+-]", "-", label(params))[:80]
    return f"{index:03d}_{text}_seed={seed}"


def check_flags(args, axes):
    """What a trial's own flags decide is not also given elsewhere."""
    given = {item.partition("=")[0] for item in args.set}
    clash = sorted(set(axes) & given)
    if clash:
        raise UserError(f"--grid and --set both give {', '.join(clash)}; give it in one")
    if "seed" in given:
        raise UserError("--set seed: each trial's seed comes from --seeds N and --seed FIRST")
    if args.env is not None and "env_id" in set(axes) | given:
        raise UserError("--env and env_id in --grid or --set both name the env; give one")
    if args.steps and "max_steps" in set(axes) | given:
        raise UserError("--steps is max_steps for every trial; drop one of them")


def check_values(base, sets, axes):
    """--set's values, then each --grid value on its own (both ends of a range), as a run
    would refuse them: one line naming the flag."""
    apply_overrides(base, sets)
    for name, values in axes.items():
        ends = [values.low, values.high] if isinstance(values, Range) else values
        for value in ends:
            if isinstance(values, Range) and values.kind != "int":
                value = repr(float(value))
            try:
                apply_overrides(base, [*sets, f"{name}={value}"])
            except UserError as error:
                reason = str(error).split(": ", 1)[-1]
                raise UserError(f"--grid {name}={value}: {reason}") from None


def check_trial(base, sets, seed, name):
    """The trial's settings as its run will read them, or one line saying which is refused."""
    try:
        config = apply_overrides(base.replace(seed=seed), sets)
    except UserError as error:
        raise UserError(f"trial {name}: {error}") from None
    if config.max_steps is None:
        raise UserError("a sweep's trials need a budget: give --steps N (this preset sets no "
                        "max_steps)")
    environment.describe(config)  # an unknown env id: one line, now
    return config


def check_envs(plugin, configs, at_once):
    """Each distinct env the trials make is made once here, so what a run refuses about it
    (no discrete actions, a setting for another kind of env, no bounds to normalise by) is
    refused now; the replay memories of the trials that run at once must fit in memory."""
    from keras_dqn import building, replay_memory
    seen, largest = set(), 0
    for config in configs:
        key = (config.env_id, config.repeat_action_probability, config.action_repeat,
               *(getattr(config, name) for name in config.fixed_on_load()))
        if key in seen:
            continue
        seen.add(key)
        env, pipeline = plugin.make_env(config)
        try:
            building.observation_bounds(config, env.observation_space)
            largest = max(largest, replay_memory.replay_bytes(config, pipeline))
        finally:
            env.close()
    needed, free = largest * at_once, replay_memory.available_memory()
    if free is not None and needed > free:
        raise UserError(f"{at_once} trials at once need up to {needed / 1e9:.2f} GB of replay "
                        f"memory but {free / 1e9:.2f} GB is free; raise --cpus-per-trial (fewer "
                        f"at once) or lower memory_size")


def plan(args, plugins, default_preset, module, at_once):
    """The sweep's state (sweep.json): every trial's folder name and arguments, all checked.
    `at_once`: how many trials may run at the same time on this machine."""
    preset_name = args.config or default_preset
    plugin, base = plugin_module.find_preset(preset_name, plugins)
    if args.env is not None:
        base = base.replace(env_id=args.env)
    axes = parse_grid(args.grid, base)
    check_flags(args, axes)
    budget = [f"max_steps={args.steps}"] if args.steps else []
    check_values(base, [*args.set, *budget], axes)
    found = configurations(axes, args.samples, np.random.default_rng(args.seed))
    seeds = list(range(args.seed, args.seed + args.seeds))
    trials, configs = [], {}
    for index, params in enumerate(found):
        for seed in seeds:
            sets = [*args.set, *budget, *(f"{k}={v}" for k, v in params.items())]
            name = folder_name(len(trials), params, seed)
            config = check_trial(base, sets, seed, name)
            if seed == seeds[0] and config in configs:
                raise UserError(f"--grid: {label(params)} and {label(found[configs[config]])} "
                                f"are the same settings; give each value once")
            configs.setdefault(config, index)
            argv = ["--config", preset_name, "--seed", str(seed)]
            argv += ["--env", args.env] if args.env is not None else []
            argv += ["--set", *sets] if sets else []
            trials.append({"name": name, "configuration": index, "seed": seed, "argv": argv})
    check_envs(plugin, configs, min(at_once, len(trials)))
    return {"format": FORMAT, "module": module, "preset": preset_name, "env": args.env,
            "set": args.set, "steps": args.steps, "grid": args.grid, "samples": args.samples,
            "seeds": seeds, "cpus_per_trial": args.cpus_per_trial or 1,
            "configurations": [{"label": label(p), "params": p} for p in found],
            "trials": trials}


def read_state(sweep_dir):
    path = Path(sweep_dir) / STATE
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{sweep_dir}: no {STATE} there; give a folder made by a sweep"
                        ) from None
    except (OSError, ValueError) as error:
        raise UserError(f"{path} cannot be read ({error}); it is not a sweep this version "
                        f"wrote") from None
    if state.get("format") != FORMAT:
        raise UserError(f"{path}: sweep format {state.get('format')}, this version reads "
                        f"{FORMAT}")
    return state


def write_json(path, data):
    """`data` to `path` whole or not at all (a kill mid-write leaves the old file)."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=1))
    os.replace(partial, path)
