"""SUMO's own drivers as background traffic (`TrafficConfig.model = "sumo"`): their vehicle
type, their flows and a user's route file, as SUMO reads them. No libsumo here: this module
writes the additional file the session loads (sim/sumo_session.py) and checks what a user gave.

A driver is a SUMO vType (car following, junction model, imperfection: sigma, impatience,
jmIgnoreFoeProb ...); its attributes are SUMO's own names, written verbatim. A flow is a SUMO
<flow> on each traffic route (vehsPerHour, period, probability, departSpeed ...), from the
episode's start. A route file is a user's .rou.xml, loaded as SUMO loads route files.
"""

import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M

DRIVER_VTYPE_ID = "sumo_driver"  # the vType of the cars SUMO drives
# SUMO's passenger-car defaults (Krauss, sigma 0.5), with our cars' size: its collisions and the
# Python box check then agree
DEFAULT_DRIVER = {
    "length": CAR_LENGTH_M,
    "width": CAR_WIDTH_M,
    "accel": 2.6,
    "decel": 4.5,
    "emergencyDecel": 9.0,
    "sigma": 0.5,
    "tau": 1.0,
    "minGap": 2.5,
}
# vType attributes a driver table may set (SUMO's documentation, "Vehicle Type Parameters",
# "Car-Following Models", "Junction Model Parameters"); a name outside them is a typo
VTYPE_ATTRIBUTES = frozenset(
    "length width minGap maxSpeed desiredMaxSpeed speedFactor speedDev accel decel "
    "emergencyDecel apparentDecel sigma tau carFollowModel actionStepLength impatience "
    "laneChangeModel lcStrategic lcCooperative lcSpeedGain lcKeepRight lcAssertive "
    "lcImpatience lcSigma jmCrossingGap jmIgnoreKeepClearTime jmDriveAfterYellowTime "
    "jmDriveAfterRedTime jmDriveRedSpeed jmIgnoreFoeProb jmIgnoreFoeSpeed jmIgnoreJunctionFoeProb "
    "jmSigmaMinor jmStoplineGap jmTimegapMinor jmAdvance jmExtraGap jmStopSignWait "
    "jmAllwayStopWait minGapLat maxSpeedLat latAlignment color".split()
)
FLOW_ATTRIBUTES = frozenset(
    "vehsPerHour period probability number begin end departSpeed departLane departPos "
    "arrivalPos".split()
)
TRAFFIC_MODELS = ("intentions", "sumo")


def check_driver(attrs: dict, where: str = "traffic.driver") -> None:
    """A ConfigError naming an unknown vType attribute (SUMO would refuse the file)."""
    _check_keys(attrs, VTYPE_ATTRIBUTES, where, "a SUMO vType attribute")
    if "id" in attrs:
        raise ConfigError(f"{where}: drop 'id' (the driver type is named {DRIVER_VTYPE_ID!r})")


def check_flow(attrs: dict, where: str = "traffic.flow") -> None:
    """A ConfigError for an unknown flow attribute or a flow without a rate."""
    _check_keys(attrs, FLOW_ATTRIBUTES, where, "a SUMO flow attribute")
    rates = [k for k in ("vehsPerHour", "period", "probability", "number") if k in attrs]
    if attrs and not rates:
        raise ConfigError(
            f"{where}: a flow needs a rate: vehsPerHour, period (e.g. 'exp(0.1)' for random "
            "arrivals), probability or number"
        )


def _check_keys(attrs: dict, known: frozenset, where: str, what: str) -> None:
    if not isinstance(attrs, dict):
        raise ConfigError(f"{where} must be a table of {what}s, got {attrs!r}")
    unknown = sorted(set(attrs) - known)
    if unknown:
        raise ConfigError(
            f"{where}: {', '.join(map(repr, unknown))} is not {what}; known: "
            f"{', '.join(sorted(known))}"
        )


def check_routes_file(path: str) -> Path:
    """The user's route file, which must exist and be SUMO routes (root element <routes>)."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(
            f"traffic.routes_file {path!r} does not exist (it is read relative to the folder "
            "the command runs in)"
        )
    try:
        root = ET.parse(file).getroot()
    except ET.ParseError as exc:
        raise ConfigError(f"traffic.routes_file {path!r} is not valid XML: {exc}") from None
    if root.tag != "routes":
        raise ConfigError(
            f"traffic.routes_file {path!r} is not a SUMO route file (its root is <{root.tag}>, "
            "not <routes>); make one with randomTrips.py, duarouter or netedit"
        )
    _check_sorted(root, path)
    return file.resolve()


def _check_sorted(root, path: str) -> None:
    """SUMO skips (with a warning this tool keeps off) a departure earlier than the one before
    it: refuse such a file instead of losing its vehicles silently."""
    last, last_id = -1.0, None
    for element in root:
        when = element.get("depart") if element.tag in ("vehicle", "trip") else None
        when = element.get("begin", "0") if element.tag == "flow" else when
        try:
            t = float(when) if when is not None else None
        except ValueError:
            continue  # "triggered" and the like: SUMO's own rules
        if t is None:
            continue
        if t < last:
            raise ConfigError(
                f"traffic.routes_file {path!r}: {element.tag} {element.get('id')!r} departs at "
                f"{t:g} s, before {last_id!r} above it ({last:g} s); SUMO needs a route file "
                "sorted by departure time and would skip it"
            )
        last, last_id = t, element.get("id")


def _xml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _element(tag: str, attrs: dict) -> str:
    body = " ".join(f"{k}={quoteattr(_xml_value(v))}" for k, v in attrs.items())
    return f"  <{tag} {body}/>"


def driver_attributes(driver: dict) -> dict:
    """The drivers' vType attributes: SUMO's passenger defaults, then the user's `driver`."""
    return DEFAULT_DRIVER | driver


def driver_vtype_xml(driver: dict) -> str:
    """The additional file of the drivers' vType: SUMO's passenger defaults, then `driver`."""
    vtype = {"id": DRIVER_VTYPE_ID} | driver_attributes(driver)
    return "\n".join(["<additional>", _element("vType", vtype), "</additional>", ""])


def flows_xml(flow: dict, route_ids: list[str], end_s: float) -> str:
    """A route file of one flow per traffic route from the episode's start to `end_s`, its
    cars of the drivers' type; no flow (only the spawned cars) for an empty `flow`."""
    rows = ["<routes>"]
    if flow:
        base = {"type": DRIVER_VTYPE_ID, "begin": 0, "end": end_s, "departPos": "base"}
        base["departSpeed"] = "max"
        for route in route_ids:
            attrs = {"id": f"{route}_flow", "route": route} | base | flow
            rows.append(_element("flow", attrs))
    return "\n".join(rows + ["</routes>", ""])
