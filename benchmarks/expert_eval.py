"""Closed-loop evaluation of the privileged expert: outcome rates, speed and comfort per scenario.

    python benchmarks/expert_eval.py --episodes 50 --scenarios intersection roundabout --seed 0
    python benchmarks/expert_eval.py --scenarios intersection --set simulation_frequency=20

"NPC crash" counts the episodes in which other cars crashed (into each other or into the ego) and how many
of them did; highway-env leaves crashed cars where they stop.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

import numpy as np

from ilkit.collectors.highway.collector import outcome_of
from ilkit.collectors.highway.env import DrivingEnv
from ilkit.collectors.highway.expert import Expert
from ilkit.collectors.highway.scenarios import SCENARIOS
from ilkit.cli import parse_overrides


@dataclass
class Stats:
    outcomes: list[str] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    accs: list[float] = field(default_factory=list)
    lat_accs: list[float] = field(default_factory=list)
    failed_seeds: list[tuple[int, str]] = field(default_factory=list)
    crashed_npcs: list[int] = field(default_factory=list)
    seconds: float = 0.0


def run_episode(env: DrivingEnv, expert: Expert, seed: int, stats: Stats) -> None:
    obs, info = env.reset(seed=seed)
    expert.reset(env)
    t0 = time.perf_counter()
    steps, done, truncated = 0, False, False
    crashed: set[int] = set()
    while not (done or truncated):
        action = expert.act(env)
        obs, _, done, truncated, info = env.step(action)
        steps += 1
        crashed.update(id(v) for v in env.sim.road.vehicles if v is not env.sim.vehicle and v.crashed)
        stats.accs.append(float(action[0]))
        ax, ay, heading = (obs["observation.state"][k] for k in (6, 7, 2))
        if steps > 1:
            stats.lat_accs.append(abs(-ax * np.sin(heading) + ay * np.cos(heading)))
    stats.seconds += time.perf_counter() - t0
    stats.lengths.append(steps)
    stats.crashed_npcs.append(len(crashed))
    outcome = outcome_of(info)
    stats.outcomes.append(outcome)
    if outcome != "success":
        stats.failed_seeds.append((seed, outcome))


def evaluate(scenario: str, episodes: int, seed: int, config: dict | None = None) -> Stats:
    env = DrivingEnv(scenario, images=False, config=config)
    expert = Expert()
    stats = Stats()
    for k in range(episodes):
        run_episode(env, expert, seed + k, stats)
    return stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0, help="first seed; episode k uses seed + k")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a highway-env config entry of every scenario run")
    args = parser.parse_args()
    config = parse_overrides(args.set)
    header = (f"{'scenario':<13}{'success':>8}{'collide':>8}{'offroad':>8}{'timeout':>8}{'len':>7}"
              f"{'steps/s':>9}{'min acc':>8}{'p1 acc':>8}{'p95 lat':>8}{'max lat':>8}{'NPC crash':>14}")
    print(header)
    for scenario in args.scenarios:
        st = evaluate(scenario, args.episodes, args.seed, config)
        rate = {o: st.outcomes.count(o) / len(st.outcomes) for o in ("success", "collision", "offroad", "timeout")}
        accs, lat = np.array(st.accs), np.array(st.lat_accs)
        print(f"{scenario:<13}{rate['success']:>8.2f}{rate['collision']:>8.2f}{rate['offroad']:>8.2f}"
              f"{rate['timeout']:>8.2f}{np.mean(st.lengths):>7.0f}{sum(st.lengths) / st.seconds:>9.0f}"
              f"{accs.min():>8.1f}{np.percentile(accs, 1):>8.1f}{np.percentile(lat, 95):>8.1f}{lat.max():>8.1f}"
              f"{sum(n > 0 for n in st.crashed_npcs):>7} eps {sum(st.crashed_npcs):>3}")
        if st.failed_seeds:
            print(f"  failed: {st.failed_seeds}")


if __name__ == "__main__":
    main()
