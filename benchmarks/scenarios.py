"""The benchmark's scenarios: generators of closed-loop episodes (see ``diffik bench``).

The generators are defined in :mod:`diffik.bench.scenarios`, inside the package,
so that ``diffik bench``, its worker processes and Dask workers can import them
from an installed diffik; this file re-exports them and, run as a script,
lists them with their methods::

    python benchmarks/scenarios.py
"""

from __future__ import annotations

from diffik.bench.scenarios import (
    SCALING_LINKS,
    SCENARIOS,
    get_scenario,
    make_method,
    method_keys,
    scenario_names,
    solver_names,
)

__all__ = [
    "SCALING_LINKS",
    "SCENARIOS",
    "get_scenario",
    "make_method",
    "method_keys",
    "scenario_names",
    "solver_names",
]


def main() -> None:
    """Print every scenario with its scene, levels, steps and runs."""
    for name in scenario_names():
        s = get_scenario(name)
        print(f"{name:16s} {s.scene:16s} levels={s.nlevels} steps={s.steps:3d} runs={s.runs}"
              f"  {s.description}")  # fmt: skip
    keys = method_keys(get_scenario(scenario_names()[0]))
    print("methods:", ", ".join("/".join(k) for k in keys))


if __name__ == "__main__":
    main()
