"""Scenario specs: a human-readable TOML file per scenario, validated into dataclasses.

A spec describes the ego's straight route (driving east along y = 0) and any number of straight
crossing roads at right angles to it. Example (`sumo_scenarios/double_d8.toml`):

    name = "double_d8"
    [ego]
    approach_m = 100.0      # route length before the first crossing point
    exit_m = 30.0           # route length after the last crossing point
    lane_width_m = 3.2
    speed_limit_mps = 30.0
    [[crossing]]
    offset_m = 0.0          # crossing point along the ego route, from the first crossing
    from_side = "right"     # traffic comes from the ego's right (drives north) or "left"
    [[crossing]]
    offset_m = 8.0
    from_side = "left"

Every crossing field except offset_m has a default (see CrossingSpec).

A spec may instead name an existing SUMO network and routes through it (`NetworkScenarioSpec`,
"your own intersection"; the conflict zones are then measured from the lane geometry):

    name = "my_junction"
    [network]
    file = "junction.net.xml"          # relative to this spec
    [ego]
    route = ["edgeA", "edgeB"]         # consecutive edges; internal lanes are found by SUMO
    [[traffic]]
    route = ["edgeC", "edgeD"]         # one background route per table (any number)
"""

import difflib
import hashlib
import math
import re
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.families import FAMILIES


def _scenario_dir() -> Path:
    """The committed scenarios: sumo_scenarios/ of a source checkout (editable install), else
    the copy a wheel ships as rlmpc_sumo/scenario_data/ (pyproject.toml)."""
    package = Path(__file__).resolve().parents[1]
    checkout = package.parent / "sumo_scenarios"
    return checkout if checkout.is_dir() else package / "scenario_data"


SCENARIO_DIR = _scenario_dir()
LANE_WIDTH_RANGE_M = (2.0, 10.0)  # [m] a car is 2 m wide; a one-lane road is not 10 m wide
MAX_SPEED_LIMIT_MPS = 60.0  # [m/s] the vType's maxSpeed (network.py): SUMO would cap above it


@dataclass(frozen=True)
class EgoRouteSpec:
    """The ego's straight route, driving east."""

    approach_m: float = 100.0  # [m] route length before the first crossing point
    exit_m: float = 30.0  # [m] route length after the last crossing point
    lane_width_m: float = 3.2  # [m]
    speed_limit_mps: float = 30.0  # [m/s] also the MPC's speed reference and v_max


@dataclass(frozen=True)
class CrossingSpec:
    """One one-lane, one-way road crossing the ego route at right angles."""

    offset_m: float  # [m] crossing point along the ego route, measured from the first crossing
    from_side: str = "right"  # "right": traffic drives north; "left": traffic drives south
    lane_width_m: float = 3.2  # [m]
    speed_limit_mps: float = 30.0  # [m/s]
    approach_m: float = 100.0  # [m] road length before the crossing point
    exit_m: float = 50.0  # [m] road length after the crossing point


@dataclass(frozen=True)
class ScenarioSpec:
    """A whole scenario: the ego route and its crossing roads, ordered along the ego route."""

    name: str
    ego: EgoRouteSpec
    crossings: tuple[CrossingSpec, ...]
    description: str = ""

    @property
    def d_cross_m(self) -> float | None:
        """[m] spacing of the first two crossings, None for a single crossing."""
        if len(self.crossings) < 2:
            return None
        return self.crossings[1].offset_m - self.crossings[0].offset_m


@dataclass(frozen=True)
class OwnEgoSpec:
    """The ego on a route through an existing network."""

    route: tuple[str, ...]  # edge ids in driving order
    speed_limit_mps: float | None = None  # [m/s] the MPC's speed reference and the start speed
    # cap; None: the network's lane speed before the junction (ScenarioGeometry says which)


@dataclass(frozen=True)
class TrafficRouteSpec:
    """One route of background cars through the network."""

    route: tuple[str, ...]  # edge ids in driving order


@dataclass(frozen=True)
class NetworkScenarioSpec:
    """A scenario on an existing SUMO network: the ego's route and the background routes."""

    name: str
    network_file: str  # the .net.xml, relative to the spec's folder
    ego: OwnEgoSpec
    traffic: tuple[TrafficRouteSpec, ...]
    description: str = ""
    spec_dir: str = ""  # the folder of the spec file (not recorded: a machine's path)

    d_cross_m = None  # no paper spacing: the episode records leave it empty

    @property
    def network_path(self) -> Path:
        return Path(self.spec_dir) / self.network_file


def _build(cls, table: dict, where: str):
    """Construct a spec dataclass from a TOML table, naming unknown/missing/mistyped fields."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table, got {type(table).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ScenarioError(f"{where}: unknown field(s) {unknown}; allowed: {sorted(known)}")
    values = {}
    for name, value in table.items():
        expected = known[name].type
        if expected in (float, float | None):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ScenarioError(f"{where}.{name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ScenarioError(f"{where}.{name}: expected a finite number, got {value!r}")
            value = float(value)
        elif expected is str and not isinstance(value, str):
            raise ScenarioError(f"{where}.{name}: expected a string, got {value!r}")
        elif expected == tuple[str, ...]:
            if (
                not isinstance(value, list)
                or not value
                or not all(isinstance(v, str) and v for v in value)
            ):
                raise ScenarioError(
                    f'{where}.{name}: expected a list of edge ids, e.g. ["a", "b"], got {value!r}'
                )
            value = tuple(value)
        values[name] = value
    try:
        return cls(**values)
    except TypeError as exc:  # a required field is missing
        raise ScenarioError(f"{where}: {exc}".replace("__init__() ", "")) from None


def _validate(spec: ScenarioSpec, where: str) -> None:
    """Reject contradictory geometry with a message that says how to fix it."""
    if not spec.crossings:
        raise ScenarioError(f"{where}: a scenario needs at least one [[crossing]] table")
    for value, label in [
        (spec.ego.approach_m, "ego.approach_m"),
        (spec.ego.exit_m, "ego.exit_m"),
        (spec.ego.lane_width_m, "ego.lane_width_m"),
        (spec.ego.speed_limit_mps, "ego.speed_limit_mps"),
    ]:
        if value <= 0:
            raise ScenarioError(f"{where}: {label} must be positive, got {value}")
    for label, lane in [
        ("ego", spec.ego),
        *((f"crossing[{i}]", c) for i, c in enumerate(spec.crossings)),
    ]:
        lo, hi = LANE_WIDTH_RANGE_M
        if not lo <= lane.lane_width_m <= hi:
            raise ScenarioError(
                f"{where}: {label}.lane_width_m must lie in [{lo}, {hi}] m (a car is 2 m wide), "
                f"got {lane.lane_width_m}"
            )
        if lane.speed_limit_mps > MAX_SPEED_LIMIT_MPS:
            raise ScenarioError(
                f"{where}: {label}.speed_limit_mps must be at most {MAX_SPEED_LIMIT_MPS} m/s, "
                f"got {lane.speed_limit_mps}"
            )
    if spec.crossings[0].offset_m != 0.0:
        raise ScenarioError(
            f"{where}: the first crossing must have offset_m = 0 (offsets are "
            f"measured from it), got {spec.crossings[0].offset_m}"
        )
    for i, c in enumerate(spec.crossings):
        tag = f"{where}: crossing[{i}]"
        if c.from_side not in ("right", "left"):
            raise ScenarioError(f"{tag}.from_side must be 'right' or 'left', got {c.from_side!r}")
        if min(c.lane_width_m, c.speed_limit_mps, c.approach_m, c.exit_m) <= 0:
            raise ScenarioError(
                f"{tag}: lane_width_m, speed_limit_mps, approach_m and exit_m must be positive"
            )
        if c.approach_m < 60.0:
            raise ScenarioError(
                f"{tag}.approach_m must be >= 60 m so cars can spawn up to 55 m "
                f"before the crossing, got {c.approach_m}"
            )
        if i > 0:
            prev = spec.crossings[i - 1]
            gap = c.offset_m - prev.offset_m
            need = (c.lane_width_m + prev.lane_width_m) / 2
            if gap <= need:
                raise ScenarioError(
                    f"{tag}.offset_m: crossings must be ordered along the ego "
                    f"route and {need} m apart at least (lane widths), got a "
                    f"spacing of {gap} m"
                )
    if spec.ego.approach_m < 60.0:
        raise ScenarioError(
            f"{where}: ego.approach_m must be >= 60 m so the ego can spawn up to "
            f"55 m before the first crossing, got {spec.ego.approach_m}"
        )


def spec_record(spec) -> dict:
    """The spec as plain data, one entry per crossing ("crossing[0]", ...; "traffic[0]", ...
    for a network spec, with the network's SHA-256): what a generated network records it was
    made from, so a stale one can say which field changed."""
    if isinstance(spec, NetworkScenarioSpec):
        record = asdict(spec)
        del record["spec_dir"]
        routes = record.pop("traffic")
        digest = hashlib.sha256(spec.network_path.read_bytes()).hexdigest()
        record["network_sha256"] = digest
        return record | {f"traffic[{i}]": r for i, r in enumerate(routes)}
    record = asdict(spec)
    crossings = record.pop("crossings")
    return record | {f"crossing[{i}]": c for i, c in enumerate(crossings)}


def _parse_network_spec(data: dict, name: str, where: str, spec_dir: Path):
    """The network form of a spec (a [network] table): keys checked, the file must exist."""
    unknown = sorted(set(data) - {"name", "description", "network", "ego", "traffic"})
    if unknown:
        raise ScenarioError(
            f"{where}: unknown top-level field(s) {unknown}; a spec with [network] allows: "
            "name, description, [network], [ego], [[traffic]]"
        )
    network = data["network"]
    if not isinstance(network, dict) or set(network) != {"file"}:
        raise ScenarioError(f'{where}: [network] must hold exactly file = "NAME.net.xml"')
    if not isinstance(network["file"], str) or not network["file"].endswith(".net.xml"):
        raise ScenarioError(f"{where}: [network] file must name a .net.xml file")
    if "route" not in data.get("ego", {}):
        raise ScenarioError(f'{where}: [ego] needs route = ["edge", ...] (its edge ids)')
    ego = _build(OwnEgoSpec, data["ego"], f"{where} [ego]")
    if ego.speed_limit_mps is not None and not 0 < ego.speed_limit_mps <= MAX_SPEED_LIMIT_MPS:
        raise ScenarioError(
            f"{where}: ego.speed_limit_mps must lie in (0, {MAX_SPEED_LIMIT_MPS}] m/s"
        )
    raw = data.get("traffic", [])
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"{where}: a spec with [network] needs at least one [[traffic]] route")
    traffic = tuple(
        _build(TrafficRouteSpec, t, f"{where} [[traffic]] #{i}") for i, t in enumerate(raw)
    )
    spec = NetworkScenarioSpec(
        name, network["file"], ego, traffic, str(data.get("description", "")), str(spec_dir)
    )
    if not spec.network_path.is_file():
        raise ScenarioError(
            f"{where}: the network {network['file']!r} does not exist (it is read relative to "
            "the spec's folder)"
        )
    root = _root_element(spec.network_path)
    if root != "net":  # else read as a network without the route's edges
        what = f"its first element is <{root}>" if root else "it is not XML"
        raise ScenarioError(
            f"{where}: the network {network['file']!r} is not a SUMO network ({what}, a SUMO "
            "network's is <net>): a web page saved under its name? Save the raw file, or make "
            "one with netconvert or netedit"
        )
    return spec


def _root_element(path: Path) -> str | None:
    """The tag of an XML file's first element, read no further than it (None: no XML); an
    HTML page's is html, though the rest of it may be no XML."""
    parser = ET.XMLPullParser(events=("start",))
    with open(path, "rb") as f:
        while chunk := f.read(1 << 14):
            parser.feed(chunk)
            try:
                for _, element in parser.read_events():
                    return element.tag
            except ET.ParseError:
                return None
    return None


def parse_spec(text: str, where: str, spec_dir: Path | None = None):
    """Parse and validate spec text; `where` names the source in error messages, `spec_dir`
    is the folder a [network] file is read from (the spec file's folder)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    if "network" in data:
        name = data.get("name")
        if not isinstance(name, str) or not name.replace("_", "").isalnum():
            raise ScenarioError(
                f"{where}: 'name' must be a string of letters, digits and '_', got {name!r}"
            )
        return _parse_network_spec(data, name, where, spec_dir or Path.cwd())
    unknown = sorted(set(data) - {"name", "description", "ego", "crossing"})
    if unknown:
        raise ScenarioError(
            f"{where}: unknown top-level field(s) {unknown}; allowed: name, "
            "description, [ego], [[crossing]]"
        )
    name = data.get("name")
    if not isinstance(name, str) or not name.replace("_", "").isalnum():
        raise ScenarioError(
            f"{where}: 'name' must be a string of letters, digits and '_', got {name!r}"
        )
    ego = _build(EgoRouteSpec, data.get("ego", {}), f"{where} [ego]")
    raw = data.get("crossing", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: 'crossing' must be an array of tables ([[crossing]])")
    crossings = tuple(
        _build(CrossingSpec, t, f"{where} [[crossing]] #{i}") for i, t in enumerate(raw)
    )
    spec = ScenarioSpec(name, ego, crossings, str(data.get("description", "")))
    _validate(spec, where)
    return spec


def load_spec(path: Path) -> ScenarioSpec:
    """Read a spec file, raising ScenarioError with the path if it is missing or invalid."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario spec {path} does not exist")
    spec = parse_spec(path.read_text(), str(path), path.resolve().parent)
    if spec.name != path.stem:
        raise ScenarioError(f"{path}: name = {spec.name!r} must match the file name {path.stem!r}")
    return spec


def natural_key(name: str) -> list:
    """Sort key with the numbers in a name compared as numbers (double_d4 before double_d12)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def available_scenarios(scenario_dir: Path = SCENARIO_DIR) -> list[str]:
    """Names of the committed scenario specs, in natural order."""
    return sorted((p.stem for p in Path(scenario_dir).glob("*.toml")), key=natural_key)


def resolve_spec(name_or_path: str, scenario_dir: Path = SCENARIO_DIR) -> ScenarioSpec:
    """A scenario by name (from sumo_scenarios/) or by path to a .toml file."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml":
        return load_spec(candidate)
    path = Path(scenario_dir) / f"{name_or_path}.toml"
    if not path.is_file():
        names = available_scenarios(scenario_dir)
        close = difflib.get_close_matches(name_or_path, [*names, *FAMILIES], n=1)
        raise ScenarioError(
            f"unknown scenario {name_or_path!r}; "
            + (f"did you mean {close[0]!r}? " if close else "")
            + f"available: {', '.join(names)}; families: {', '.join(FAMILIES)} (or a path to "
            "a .toml spec)"
        )
    return load_spec(path)
