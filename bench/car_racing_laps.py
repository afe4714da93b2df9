"""Where a CarRacing checkpoint's test points go: each test episode sorted by how its lap ended.

    python bench/car_racing_laps.py --load RUN/best.h5 [--episodes 100] [--seed S] [--trace K ...]

It plays the same episodes as `python -m car_racing results` (the same tracks, epsilon 0, whole
episodes) and reads the env's tile count at each episode's end. CarRacing-v3 ends a lap only
when every tile is visited (its 95% rule is checked only on a first visit of tile 0, which the
start has already made: Gymnasium issue #1269, open), so a lap that skips one tile runs on to
the 1,000-frame cap and scores 1000 * visited / tiles - 100, about 890. The classes:
  lap       every tile visited, the episode ended early (score 1000 - frames / 10)
  near      at least 90% of the tiles, the cap reached (a tile or a few skipped)
  off       under 90%: the car left the track and did not get back in time
--trace K prints test episode K (from 1) step by step: a line each time the skipped count
changes and every 40th agent step, with the action, the speed and the wheels on the road.
"""
import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
NEAR = 0.9


class LapRecord(gym.Wrapper):
    """Appends (tiles visited, track tiles, env frames, tiles skipped) at each episode's end:
    skipped tiles are the unvisited ones behind the furthest visited tile. Episodes numbered
    in `trace` (from 1) are printed step by step."""

    def __init__(self, env, trace=()):
        super().__init__(env)
        self.laps, self.trace = [], set(trace)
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
            skipped = skipped_tiles([tile.idx for tile in car.road if tile.road_visited])
            self.laps.append((car.tile_visited_count, len(car.track), frames, skipped))
        return observation, reward, terminated, truncated, info

    def print_step(self, car, action):
        visited = [tile.idx for tile in car.road if tile.road_visited]
        skipped = skipped_tiles(visited)
        if skipped != self.skipped or self.steps % 40 == 0:
            speed = np.linalg.norm(car.car.hull.linearVelocity)
            on_road = sum(bool(wheel.tiles) for wheel in car.car.wheels)
            print(f"episode {len(self.laps) + 1} step {self.steps}: action {action}, furthest "
                  f"tile {max(visited)} of {len(car.track)}, skipped {skipped}, speed "
                  f"{speed:.0f}, wheels on road {on_road}", flush=True)
        self.skipped = skipped


def skipped_tiles(visited):
    """Unvisited tiles behind the furthest visited one (tiles are numbered from the start
    along the way the car faces)."""
    return max(visited, default=-1) + 1 - len(visited)


def lap_class(visited, tiles):
    if visited == tiles:
        return "lap"
    return "near" if visited >= NEAR * tiles else "off"


def main(argv=None):
    import cli
    import evaluation
    from car_racing.__main__ import REPORTS
    from car_racing.results import parse_args
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--load", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--trace", type=int, nargs="+", default=[], metavar="K")
    mine = parser.parse_args(argv)
    args = parse_args(["--load", mine.load, "--episodes", str(mine.episodes)]
                      + (["--seed", str(mine.seed)] if mine.seed is not None else []))
    report, config, meta = cli.resolve_config(args, REPORTS, "car_racing")
    env, pipeline = report.make_env(config, for_eval=True)
    env = LapRecord(env, mine.trace)
    agent = cli.prepared_agent(args, report, config, meta, env, pipeline, training=False)
    result = evaluation.evaluate(agent, env, pipeline, mine.episodes, seed=config.seed + 1)
    env.close()
    scores = np.asarray(result["scores"])
    classes = [lap_class(visited, tiles) for visited, tiles, *_ in env.laps]
    print(f"{len(scores)} test episodes of {mine.load}: {scores.mean():.1f} ± {scores.std():.1f}")
    summary = {}
    for name in ("lap", "near", "off"):
        picked = [i for i, c in enumerate(classes) if c == name]
        if not picked:
            print(f"  {name:5s}   0")
            continue
        part = scores[picked]
        share = np.mean([env.laps[i][0] / env.laps[i][1] for i in picked])
        frames = np.mean([env.laps[i][2] for i in picked])
        skipped = np.mean([env.laps[i][3] for i in picked])
        print(f"  {name:5s} {len(picked):3d}  score {part.mean():6.1f} ± {part.std():5.1f} "
              f"(min {part.min():.1f}, max {part.max():.1f})  tiles {share:.1%}  "
              f"frames {frames:.0f}  skipped {skipped:.1f}")
        summary[name] = {"episodes": len(picked), "mean": float(part.mean()),
                         "tiles": float(share), "frames": float(frames),
                         "skipped": float(skipped)}
    print(json.dumps({"mean": float(scores.mean()), "std": float(scores.std()),
                      "episodes": len(scores), "classes": summary,
                      "laps": [list(lap) for lap in env.laps]}))


if __name__ == "__main__":
    main()
