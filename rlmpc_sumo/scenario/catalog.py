"""Scenario names -> generated geometry. A name is a committed spec (`single`, `double_d8`), a
family (`double`: one of double_d4..double_d40 drawn per episode; `double_between`: double_d6,
d18, d35), or a path to a .toml spec."""

from pathlib import Path

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.conflicts import read_own_geometry
from rlmpc_sumo.scenario.families import FAMILIES
from rlmpc_sumo.scenario.geometry import ScenarioGeometry, read_geometry
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, NetworkScenarioSpec, ScenarioSpec, resolve_spec


def scenario_folder(spec: ScenarioSpec, name_or_path: str) -> Path:
    """Where a spec's generated files live: next to its .toml, in a folder named after it."""
    candidate = Path(name_or_path)
    base = candidate.parent if candidate.suffix == ".toml" else SCENARIO_DIR
    return base / spec.name


def load_scenario(name_or_path: str) -> tuple[ScenarioSpec, ScenarioGeometry]:
    spec = resolve_spec(name_or_path)
    read = read_own_geometry if isinstance(spec, NetworkScenarioSpec) else read_geometry
    return spec, read(spec, scenario_folder(spec, name_or_path))


def load_scenarios(name_or_path: str) -> list[tuple[ScenarioSpec, ScenarioGeometry]]:
    """All scenarios a name stands for (several for a family)."""
    members = FAMILIES.get(name_or_path, (name_or_path,))
    try:
        return [load_scenario(m) for m in members]
    except ScenarioError as exc:
        if name_or_path in FAMILIES:
            raise ScenarioError(f"scenario family {name_or_path!r}: {exc}") from None
        raise
