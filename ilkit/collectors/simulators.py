"""Which simulator runs a scenario. Importing this module is cheap; `simulator()` imports the simulator.

A simulator package `ilkit.collectors.<name>` exposes a `collector` module with: NAME, SCENARIOS, FPS,
ROBOT_TYPE, SCHEMA_VERSION, IMAGE_KEY, `features(images)`, `scenario_config(scenario, overrides)`,
`description(scenario)`, `make_env(scenario, images, config)`, `make_expert()`, `storage(episode)` (the
episode's frames as stored: a picklable iterable, iterated where the episode is written) and
`run_episode(env, expert, seed, student=None)`. `ilkit collect`, `ilkit dagger` and the benches use only these.
"""

from __future__ import annotations

import importlib
from types import ModuleType

SCENARIO_SIMULATORS = {
    "highway": "highway", "merge": "highway", "roundabout": "highway", "intersection": "highway",
    "drone-construction": "pybullet",
}
SCENARIO_NAMES = tuple(SCENARIO_SIMULATORS)


class UnknownScenarioError(ValueError):
    """An unknown scenario name, or scenarios of different simulators in one dataset."""


def simulator(scenarios: str | list[str] | tuple[str, ...]) -> ModuleType:
    """The collector module of the simulator that runs `scenarios` (all must share one)."""
    names = [scenarios] if isinstance(scenarios, str) else list(scenarios)
    unknown = [s for s in names if s not in SCENARIO_SIMULATORS]
    if unknown or not names:
        raise UnknownScenarioError(f"unknown scenario {', '.join(unknown) or repr(scenarios)}; "
                                   f"choose from: {', '.join(SCENARIO_NAMES)}")
    sims = {SCENARIO_SIMULATORS[s] for s in names}
    if len(sims) > 1:
        raise UnknownScenarioError(f"scenarios {', '.join(names)} run on different simulators "
                                   f"({', '.join(sorted(sims))}); one dataset holds one simulator's scenarios")
    return importlib.import_module(f"ilkit.collectors.{sims.pop()}.collector")
