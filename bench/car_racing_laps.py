"""Where a CarRacing checkpoint's test points go: each test episode sorted by how its lap ended.

    python bench/car_racing_laps.py --load RUN/best.h5 [--episodes 100] [--seed S] [--trace K ...]

It plays the same episodes as `python -m car_racing results` (the same tracks, epsilon 0, whole
episodes) and reads the env's tile count at each episode's end. CarRacing-v3 ends an episode
when every tile is visited, when the car leaves the playfield (-100), or at the 1,000-frame
cap. Its 95% lap rule never fires: it is checked only when tile 0 is first touched, which
happens at the start (Gymnasium issue #1269, open). So a lap that skips one tile of N drives
on to the cap and scores 1000 * (N - 1) / N - 100, about 896. The classes:
  lap       every tile visited (score 1000 - frames / 10)
  near      at least 90% of the tiles, not all: the cap reached, or the playfield left
  off       under 90%: the car left the track and did not get back in time
"skipped" counts the unvisited tiles behind the furthest visited one (a car that turns round
onto the last tiles counts nearly all as skipped); "out" counts the playfield exits.
--trace K prints test episode K (from 1) step by step: a line each time the skipped count
changes and every 40th agent step, with the action (steer, gas, brake), the speed and the
wheels on the road.
"""
import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from keras_dqn.car_racing.car_dqn import skipped_tiles, visited_tiles  # noqa: E402
NEAR = 0.9


class LapRecord(gym.Wrapper):
    """Appends (tiles visited, track tiles, env frames, tiles skipped, left the playfield) at
    each episode's end. Episodes numbered in `trace` (from 1) are printed step by step, their
    actions as rows of `table`."""

    def __init__(self, env, trace=(), table=None):
        super().__init__(env)
        self.laps, self.trace, self.table = [], set(trace), table
        self.steps = self.skipped = 0

    def reset(self, **kwargs):
        self.steps = self.skipped = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        car = self.env.unwrapped
        self.steps += 1
        if len(self.laps) + 1 in self.trace:
            self.print_step(car, action)
        if terminated or truncated:
            frames = round(car.t * 50) - 1  # 1/50 s a frame; reset's step(None) is one
            skipped = skipped_tiles(visited_tiles(car))
            out = (terminated and car.tile_visited_count < len(car.track)
                   and not info.get("early_stop"))
            self.laps.append((car.tile_visited_count, len(car.track), frames, skipped, out))
        return observation, reward, terminated, truncated, info

    def print_step(self, car, action):
        visited = visited_tiles(car)
        skipped = skipped_tiles(visited)
        if skipped != self.skipped or self.steps % 40 == 0:
            speed = np.linalg.norm(car.car.hull.linearVelocity)
            on_road = sum(bool(wheel.tiles) for wheel in car.car.wheels)
            shown = action if self.table is None else tuple(self.table[action].tolist())
            print(f"episode {len(self.laps) + 1} step {self.steps}: action {shown}, furthest "
                  f"tile {max(visited)} of {len(car.track)}, skipped {skipped}, speed "
                  f"{speed:.0f}, wheels on road {on_road}", flush=True)
        self.skipped = skipped


def lap_class(visited, tiles):
    if visited == tiles:
        return "lap"
    return "near" if visited >= NEAR * tiles else "off"


def class_summary(scores, laps):
    """{class: its episodes' count, mean score ± std, min, max, tile share, frames, skipped
    tiles and playfield exits}, for the classes that occur."""
    classes = [lap_class(visited, tiles) for visited, tiles, *_ in laps]
    summary = {}
    for name in ("lap", "near", "off"):
        picked = [i for i, c in enumerate(classes) if c == name]
        if picked:
            part, rows = scores[picked], np.asarray([laps[i] for i in picked], dtype=float)
            summary[name] = {"episodes": len(picked), "mean": float(part.mean()),
                             "std": float(part.std()), "min": float(part.min()),
                             "max": float(part.max()),
                             "tiles": float(np.mean(rows[:, 0] / rows[:, 1])),
                             "frames": float(rows[:, 2].mean()),
                             "skipped": float(rows[:, 3].mean()), "out": int(rows[:, 4].sum())}
    return summary


def main(argv=None):
    """The command line, under cli.guarded as main.py's is (a UserError: one line, exit 2)."""
    from keras_dqn import cli
    return cli.guarded(lambda: play_test(sys.argv[1:] if argv is None else argv))


def play_test(argv):
    from keras_dqn import building, cli
    from keras_dqn import evaluation
    from keras_dqn.errors import UserError
    from keras_dqn.car_racing.__main__ import PLUGINS
    from keras_dqn.car_racing.car_dqn import action_table
    from keras_dqn.car_racing.results import parse_args
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--load", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, help="as results --seed: the tracks are seeded S + 1")
    parser.add_argument("--trace", type=int, nargs="+", default=[], metavar="K")
    mine = parser.parse_args(argv)
    if not all(1 <= k <= mine.episodes for k in mine.trace):
        raise UserError(f"--trace {mine.trace}: episodes are numbered 1 to --episodes "
                        f"({mine.episodes})")
    args = parse_args(["--load", mine.load, "--episodes", str(mine.episodes)]
                      + (["--seed", str(mine.seed)] if mine.seed is not None else []))
    plugin, config, meta = cli.resolve_config(args, PLUGINS, "car_racing")
    env, pipeline = plugin.make_env(config, for_eval=True)
    env = LapRecord(env, mine.trace, action_table(config.car_actions))
    try:
        agent = building.prepared_agent(args.load, plugin, config, meta, env, pipeline, training=False)
        result = evaluation.evaluate(agent, env, pipeline, mine.episodes, seed=config.seed + 1)
    finally:
        env.close()
    scores = np.asarray(result["scores"])
    summary = class_summary(scores, env.laps)
    print(f"{len(scores)} test episodes of {mine.load}: {scores.mean():.1f} ± {scores.std():.1f}")
    for name, row in summary.items():
        print(f"  {name:5s} {row['episodes']:3d}  score {row['mean']:6.1f} ± {row['std']:5.1f} "
              f"(min {row['min']:.2f}, max {row['max']:.1f})  tiles {row['tiles']:.1%}  "
              f"frames {row['frames']:.0f}  skipped {row['skipped']:.1f}  out {row['out']}")
    print(json.dumps({"mean": float(scores.mean()), "std": float(scores.std()),
                      "episodes": len(scores), "scores": scores.tolist(), "classes": summary,
                      "laps": [list(lap) for lap in env.laps]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
