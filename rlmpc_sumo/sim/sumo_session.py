"""The only module that imports libsumo: start, reset, step, command speeds, read collisions.

libsumo runs ONE simulation per process (a second start would silently reset the first). A
session therefore runs in libsumo when that is free and otherwise, announced once per process
by a RuntimeWarning, over TraCI (the `traci` package: the same API, SUMO in a child process,
several times slower, the same simulation: tests/test_cosim.py runs an episode both ways).
So a second env in one process works (gymnasium's check_env, SyncVectorEnv), only slower.
`SumoConfig.backend = "traci"` asks for TraCI always, which `gui = True` (sumo-gui,
`rlmpc-sumo replay --gui`) needs: the libsumo wheel has no GUI (`libsumo.hasGUI()` is False).

Facts this relies on (docs/design.md, "SUMO facts the code relies on"; pinned in
tests/test_cosim.py):
- speed mode 32 + setSpeed each step makes SUMO apply the commanded speed exactly and ignore
  right of way; with the default Euler update, position += v_new * dt;
- libsumo holds ONE simulation per process and a second start silently resets the first, so
  this class never starts a second libsumo session (see above);
- a car added onto an occupied spot waits silently in the pending list: we check insertion;
- junction collisions are reported only with --collision.check-junctions, and with the default
  mingap factor a small gap already counts as a collision: we set it to 0.
"""

import contextlib
import io
import tempfile
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import libsumo

from rlmpc_sumo.errors import ConfigError, SimulationError
from rlmpc_sumo.scenario.geometry import ScenarioGeometry
from rlmpc_sumo.scenario.names import VTYPE_ID
from rlmpc_sumo.scenario.paths import RoutePath

SPEED_MODE_IGNORE_ALL = 32  # no safe speed, no accel/decel limits, no right of way
SPEED_MODE_SUMO = 31  # SUMO's default: safe speed, its limits, right of way (SUMO drives)
LANE_CHANGE_MODE_NONE = 0  # a car stays on the lanes of its route (own multi-lane networks)


@dataclass
class SumoConfig:
    """Options of the SUMO process."""

    step_length_s: float = 0.033  # [s] 30 Hz (paper); SUMO keeps whole ms, so 1/30 s is 33 ms
    seed: int = 42  # SUMO's own random seed (nothing here uses SUMO randomness; set for safety)
    collision_mingap_factor: float = 0.0  # 0: only true overlap is a collision
    backend: str = "libsumo"  # "libsumo" (in-process, fast) or "traci" (a SUMO process)
    gui: bool = False  # run sumo-gui instead of sumo (needs a display and backend "traci")
    outputs: tuple[str, ...] = ()  # SUMO's own output files per episode, any of SUMO_OUTPUTS
    output_dir: str = "sumo"  # their folder (simulate, evaluate and replay: OUT/sumo)


BACKENDS = ("libsumo", "traci")
# SUMO's output files: name -> its options (ego and background cars alike); a timeout's cars
# are still driving when the episode ends, so their trips are written unfinished
SUMO_OUTPUTS = {
    "tripinfo": ("--tripinfo-output", "--tripinfo-output.write-unfinished", "true"),
    "fcd": ("--fcd-output", "--fcd-output.attributes", "id,pos,lane,speed,acceleration,odometer"),
    "collision": ("--collision-output",),
}


def check_outputs(names) -> None:
    """A ConfigError naming the valid outputs for an unknown one."""
    unknown = [n for n in names if n not in SUMO_OUTPUTS]
    if unknown:
        raise ConfigError(
            f"unknown SUMO output {', '.join(map(repr, unknown))}; choose from "
            f"{', '.join(SUMO_OUTPUTS)} (comma-separated)"
        )


def output_files(folder: Path, name: str, outputs) -> dict[str, Path]:
    """The files of one episode's SUMO outputs: FOLDER/NAME.KIND.xml."""
    return {kind: Path(folder) / f"{name}.{kind}.xml" for kind in outputs}


def episode_output_name(index: int) -> str:
    """The name of episode `index`'s SUMO output files (as in episodes.csv)."""
    return f"episode_{index:06d}"


def _check_backend(cfg: SumoConfig) -> None:
    if cfg.backend not in BACKENDS:
        raise SimulationError(
            f"unknown SUMO backend {cfg.backend!r}; choose from {', '.join(BACKENDS)}"
        )
    if cfg.gui and cfg.backend != "traci":
        raise SimulationError(
            "sumo-gui needs the traci backend (this libsumo has no GUI): set backend = 'traci'"
        )


def sumo_binary(name: str) -> str:
    """Path of a SUMO executable shipped by eclipse-sumo (sumo, sumo-gui)."""
    import sumolib

    return sumolib.checkBinary(name)


@dataclass(frozen=True)
class Departure:
    """Where SUMO departs a car whose front is at a route position."""

    edge_index: int  # the route's edge it departs on (the one before, on an internal lane)
    lane_id: str  # the lane holding the front (an internal lane: ':...')
    lane_pos_m: float  # [m] the front's position along that lane
    edge_lane_id: str  # the lane of edge_index the car departs from


def depart_on(path: RoutePath, s_m: float) -> Departure:
    """Where a car with its front at route position `s_m` departs: the lane holding s_m (a
    position on a lane's start belongs to that lane), counted from that lane's start."""
    k = path.lane_at(s_m)
    normal = [i for i in range(k + 1) if not path.lane_ids[i].startswith(":")]
    return Departure(
        edge_index=len(normal) - 1,
        lane_id=path.lane_ids[k],
        lane_pos_m=s_m - path.lane_starts_m[k],
        edge_lane_id=path.lane_ids[normal[-1]],
    )


@dataclass(frozen=True)
class DriverStart:
    """A car SUMO drives from its insertion on (SumoSession.add_car)."""

    vtype_id: str  # its SUMO vType
    speed_factor: float  # its desired speed over its lane's speed limit
    min_gap_m: float  # [m] its vType's minGap (waived for the insertion step)


def _route_files(sumocfg: Path) -> list[Path]:
    """The route files a scenario's .sumocfg names (its folder's paths)."""
    node = ET.parse(sumocfg).getroot().find("input/route-files")
    if node is None:
        return []
    return [Path(sumocfg).parent / name for name in node.get("value", "").split(",") if name]


def _lane_index(lane_id: str) -> str:
    """The index of a normal lane from its id (EDGE_INDEX), as SUMO's departLane takes it."""
    return lane_id.rsplit("_", 1)[1]


class SumoSession:
    """A headless SUMO simulation of one scenario, reset between episodes without restarting."""

    _live: ClassVar["SumoSession | None"] = None  # the session holding libsumo
    _traci_sessions: ClassVar[int] = 0  # TraCI connections opened (their labels)
    _warned: ClassVar[bool] = False

    def __init__(self, geometry: ScenarioGeometry, cfg: SumoConfig | None = None):
        self.geometry = geometry
        self.cfg = cfg or SumoConfig()
        _check_backend(self.cfg)
        check_outputs(self.cfg.outputs)
        self._api = None  # libsumo, or a traci Connection (the same API)
        self._errors: tuple = (libsumo.TraCIException,)
        self.step_index = 0  # SUMO steps since start (across episodes)
        self._started = False
        self._output_name: str | None = None  # the episode SUMO writes its outputs for
        self._trimmed_routes: set[str] = set()  # routes added for later departures (per load)
        self._held: dict[str, float] = {}  # cars moved onto the network: their speed after
        # the insertion step
        self._released: dict[str, tuple[float, float]] = {}  # cars SUMO drives from the next
        # step on: ([m/s] their speed then, [m] their driver's minGap)
        self._seed: int | None = None  # this episode's SUMO seed (SUMO's drivers); None: cfg's
        self._drivers_dir: tempfile.TemporaryDirectory | None = None  # their files (below)
        self._drivers_args: list[str] = []  # SUMO options that load them ([]: none)

    # --- lifecycle -------------------------------------------------------------------------
    def _args(self) -> list[str]:
        return [
            "-c",
            str(self.geometry.sumocfg_file),
            "--step-length",
            f"{self.cfg.step_length_s}",
            "--seed",
            str(self.cfg.seed if self._seed is None else self._seed),
            "--collision.check-junctions",
            "true",
            "--collision.action",
            "warn",
            "--collision.mingap-factor",
            f"{self.cfg.collision_mingap_factor}",
            "--time-to-teleport",
            "-1",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--duration-log.disable",
            "true",
            *self._output_args(),
            *self._drivers_args,
        ]

    def use_sumo_drivers(self, vtype_xml: str, flows_xml: str, routes_file: Path | None) -> None:
        """SUMO's own drivers (traffic.model "sumo", sim/sumo_drivers.py): from the next (re)load
        on, SUMO loads their vType, their flows and a user's route file beside the scenario's
        (of the session's geometry: call again after a switch)."""
        self._drivers_dir = self._drivers_dir or tempfile.TemporaryDirectory(prefix="rlmpc_")
        folder = Path(self._drivers_dir.name)
        vtype, flows = folder / "drivers.add.xml", folder / "flows.rou.xml"
        vtype.write_text(vtype_xml)
        flows.write_text(flows_xml)
        user = [routes_file] if routes_file is not None else []
        routes = [*_route_files(self.geometry.sumocfg_file), flows, *user]
        self._drivers_args = [
            "--additional-files",
            str(vtype),
            "--route-files",
            ",".join(str(Path(r).resolve()) for r in routes),
        ]

    def _output_args(self) -> list[str]:
        if self._output_name is None:
            return []
        files = output_files(self.cfg.output_dir, self._output_name, self.cfg.outputs)
        args = []
        for kind, path in files.items():
            option, *extra = SUMO_OUTPUTS[kind]
            args += [option, str(Path(path).resolve()), *extra]
        return args

    def start(self) -> None:
        over_traci = self.cfg.backend == "traci" or SumoSession._live is not None
        binary = sumo_binary("sumo-gui" if self.cfg.gui else "sumo")
        if over_traci:
            import traci

            if self.cfg.backend == "libsumo" and not SumoSession._warned:
                SumoSession._warned = True
                warnings.warn(
                    f"a SUMO session ({SumoSession._live.geometry.name!r}) already runs in this "
                    "process and libsumo allows one: this one runs over TraCI, the same "
                    "simulation several times slower. For speed use one env per process "
                    "(gymnasium AsyncVectorEnv, SB3 SubprocVecEnv).",
                    RuntimeWarning,
                    stacklevel=2,
                )
            self._errors = (traci.exceptions.TraCIException, traci.exceptions.FatalTraCIError)
        # traci prints its connection attempts (" Retrying in 1 seconds" while SUMO opens its
        # port, on every start): kept for the error message only
        said = io.StringIO()
        try:
            if over_traci:
                SumoSession._traci_sessions += 1
                label = f"rlmpc_sumo_{SumoSession._traci_sessions}"
                with contextlib.redirect_stdout(said):
                    traci.start([binary] + self._args(), label=label)
                self._api = traci.getConnection(label)
            else:
                libsumo.start([binary] + self._args())
                self._api = libsumo
                SumoSession._live = self
        except self._errors as exc:
            printed = " ".join(said.getvalue().split())
            raise SimulationError(
                f"SUMO failed to start scenario {self.geometry.name!r}: {exc}"
                + (f" (traci: {printed})" if printed else "")
            ) from None
        self._started = True
        self._lights_off()

    def _lights_off(self) -> None:
        """Run every signalised junction unsignalised: the method decides right of way, so the
        traffic lights are switched off (scenarios generate says so when it prepares one).
        Called after every (re)load, which also drops the routes added on the fly."""
        self._trimmed_routes = set()
        self._held, self._released = {}, {}
        for tls in self.geometry.traffic_lights:
            self._api.trafficlight.setProgram(tls, "off")

    @property
    def over_traci(self) -> bool:
        """True if this session runs over TraCI (a second session, or backend 'traci')."""
        return self._started and self._api is not libsumo

    @property
    def started(self) -> bool:
        return self._started

    def switch(self, geometry: ScenarioGeometry) -> None:
        """Load another scenario's network into the running simulation (~4 ms)."""
        self._require()
        self.geometry = geometry
        self._load("cannot load network")

    def _load(self, failure: str) -> None:
        """Load the scenario afresh with today's arguments (the time is 0, no car is left)."""
        try:
            self._api.load(self._args())
        except self._errors as exc:
            raise self.error(f"{failure}: {exc}") from None
        self._lights_off()

    def open_outputs(self, name: str) -> None:
        """Start a new set of SUMO output files (SumoConfig.outputs) named `name`: the
        simulation is loaded afresh (time 0), which completes the previous set's files."""
        self._output_name = name
        Path(self.cfg.output_dir).mkdir(parents=True, exist_ok=True)
        if not self._started:
            self.start()
            return
        self._load("cannot load the network for SUMO outputs")

    def reload(self, seed: int) -> None:
        """Load the scenario afresh (time 0, no cars) with SUMO's random seed `seed`, so that
        an episode of SUMO's drivers depends on its own seed only, not on the ones before it."""
        self._seed = seed
        if not self._started:
            self.start()
            return
        self._load("cannot reload the network")

    def close(self) -> None:
        if self._drivers_dir is not None:
            self._drivers_dir.cleanup()
            self._drivers_dir, self._drivers_args = None, []
        if self._started:
            try:
                self._api.close()
            finally:
                self._started = False
                if SumoSession._live is self:
                    SumoSession._live = None

    def __enter__(self) -> "SumoSession":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- episode ---------------------------------------------------------------------------
    def clear(self) -> None:
        """Remove every vehicle: a reset without reloading the network (~0.2 ms)."""
        self._require()
        self._held, self._released = {}, {}
        for veh in self._api.vehicle.getIDList():
            self._api.vehicle.remove(veh)
        for veh in self._api.simulation.getPendingVehicles():
            self._api.vehicle.remove(veh)

    def add_car(
        self,
        veh_id: str,
        route_id: str,
        depart_pos_m: float,
        speed_mps: float,
        lane: int | None = None,
        driver: "DriverStart | None" = None,
    ) -> None:
        """Queue a car with its front at depart_pos_m on the route; inserted at the next step.
        `lane` (own networks): the start lane's index; the car then never changes lanes.
        `driver`: SUMO drives the car once it is inserted (its vType and desired speed); it
        keeps `speed_mps` through the insertion step as a commanded car does, then goes on
        from that speed as SUMO's model says (lane changes included).

        SUMO inserts it at speed 0: with its real speed, SUMO's junction insertion check refuses
        cars that could not yield to crossing traffic, which is exactly what some intentions
        do. Positions do not move in the insertion step, and from the next step on the
        commanded speed (speed mode 32) applies exactly, so the model is unaffected.

        On an own network the position may lie on any lane of the route (`depart_on`): a car
        beyond the first edge departs on the route's remaining edges; one on an internal lane of
        an upstream junction is moved there at once and held still for the insertion step.
        """
        self._require()
        path = self._route_path(route_id)
        where = depart_on(path, depart_pos_m) if path is not None else None
        try:
            vtype = VTYPE_ID if driver is None else driver.vtype_id
            if where is None or where.lane_id == path.lane_ids[0]:  # the first edge: as always
                depart_lane = "first" if lane is None else str(lane)
                self._add(veh_id, route_id, depart_lane, depart_pos_m, vtype)
            else:
                self._add_later(veh_id, route_id, path, where, vtype)
            self._api.vehicle.setSpeedMode(veh_id, SPEED_MODE_IGNORE_ALL)
            if driver is not None:
                self._api.vehicle.setSpeedFactor(veh_id, driver.speed_factor)
                # inserted where it was drawn, closer to its leader than SUMO's minGap may be
                self._api.vehicle.setMinGap(veh_id, 0.0)
                self._released[veh_id] = (speed_mps, driver.min_gap_m)
            elif lane is not None or where is not None:
                self._api.vehicle.setLaneChangeMode(veh_id, LANE_CHANGE_MODE_NONE)
            if veh_id in self._held:  # on the network already: still until the step
                self._held[veh_id] = speed_mps
                self._api.vehicle.setSpeed(veh_id, 0.0)
            else:
                self._api.vehicle.setSpeed(veh_id, speed_mps)
        except self._errors as exc:
            raise self.error(f"cannot add car {veh_id!r} on {route_id!r}: {exc}") from None

    def _add(
        self, veh_id: str, route_id: str, depart_lane: str, depart_pos_m: float, vtype: str
    ) -> None:
        self._api.vehicle.add(
            veh_id,
            route_id,
            typeID=vtype,
            depart="now",
            departLane=depart_lane,
            departPos=f"{depart_pos_m:.9f}",
            departSpeed="0",
        )

    def _add_later(
        self, veh_id: str, route_id: str, path: RoutePath, where: "Departure", vtype: str
    ):
        """A car departing beyond its route's first edge: on the route's remaining edges (a
        route added once per load); on an internal lane, moved there (SUMO departs no car on
        an internal lane, but moveTo places one exactly, its odometer counting from there)."""
        trimmed = f"{route_id}@{where.edge_index}"
        if trimmed not in self._trimmed_routes:
            self._api.route.add(trimmed, list(path.edges[where.edge_index :]))
            self._trimmed_routes.add(trimmed)
        if not where.lane_id.startswith(":"):
            self._add(veh_id, trimmed, _lane_index(where.lane_id), where.lane_pos_m, vtype)
            return
        self._add(veh_id, trimmed, _lane_index(where.edge_lane_id), 0.0, vtype)
        self._api.vehicle.moveTo(veh_id, where.lane_id, where.lane_pos_m)
        self._held[veh_id] = 0.0

    def _route_path(self, route_id: str) -> RoutePath | None:
        """The lanes of `route_id` on an own network (None on a generated one)."""
        geo = self.geometry
        if geo.ego_path is None:
            return None
        if route_id == "ego_route":
            return geo.ego_path
        return geo.crossings[int(route_id.removeprefix("x").removesuffix("_route"))].path

    def check_inserted(self, veh_ids: list[str]) -> None:
        """Raise if SUMO left any of these cars waiting instead of inserting them."""
        present = set(self._api.vehicle.getIDList())
        missing = [v for v in veh_ids if v not in present]
        if missing:
            pending = set(self._api.simulation.getPendingVehicles())
            raise self.error(
                f"SUMO did not insert car(s) {missing} (pending: "
                f"{sorted(pending & set(missing))}); their spawn spots overlap "
                "another car or lie outside the route"
            )

    # --- per step --------------------------------------------------------------------------
    def set_speed(self, veh_id: str, speed_mps: float) -> None:
        if not speed_mps >= 0.0:  # a negative speed would hand the car back to SUMO's model
            raise self.error(f"commanded speed {speed_mps} m/s for {veh_id!r} is not >= 0")
        if veh_id in self._held:  # still until the insertion step is done
            self._held[veh_id] = speed_mps
            return
        try:
            self._api.vehicle.setSpeed(veh_id, speed_mps)
        except self._errors as exc:
            raise self.error(f"cannot command car {veh_id!r}: {exc}") from None

    def step(self) -> None:
        held, self._held = self._held, {}
        released, self._released = self._released, {}
        try:
            self._api.simulationStep()
            for veh_id, speed_mps in held.items():
                self._api.vehicle.setSpeed(veh_id, speed_mps)
            for veh_id, (speed_mps, min_gap_m) in released.items():
                self._release(veh_id, speed_mps, min_gap_m)
        except self._errors as exc:
            raise self.error(f"simulation step failed: {exc}") from None
        self.step_index += 1

    def _release(self, veh_id: str, speed_mps: float, min_gap_m: float) -> None:
        """Hand an inserted car to SUMO's model, going on from `speed_mps`."""
        vehicle = self._api.vehicle
        vehicle.setMinGap(veh_id, min_gap_m)
        vehicle.setPreviousSpeed(veh_id, speed_mps)
        vehicle.setSpeed(veh_id, -1.0)  # SUMO's model from now on
        vehicle.setSpeedMode(veh_id, SPEED_MODE_SUMO)

    def driven_state(self, veh_id: str) -> tuple[float, float, float]:
        """([m] odometer, [m/s] speed, [m/s^2] acceleration) of a car SUMO drives."""
        vehicle = self._api.vehicle
        return (
            vehicle.getDistance(veh_id),
            vehicle.getSpeed(veh_id),
            vehicle.getAcceleration(veh_id),
        )

    def departed_ids(self) -> tuple[str, ...]:
        """Cars SUMO inserted in the last step (its flows and route files among them)."""
        return self._api.simulation.getDepartedIDList()

    def route_of(self, veh_id: str) -> tuple[str, tuple[str, ...]]:
        """(route id, its edges) of a car."""
        vehicle = self._api.vehicle
        return vehicle.getRouteID(veh_id), tuple(vehicle.getRoute(veh_id))

    def collisions(self) -> list[tuple[str, str]]:
        """(collider, victim) pairs SUMO detected in the last step."""
        return [(c.collider, c.victim) for c in self._api.simulation.getCollisions()]

    def vehicle_ids(self) -> tuple[str, ...]:
        return self._api.vehicle.getIDList()

    def pose(self, veh_id: str) -> tuple[float, float, float]:
        """([m] x, [m] y, [deg] heading counter-clockwise from the x axis) of the front bumper,
        as SUMO has it (its angle is clockwise from north)."""
        x, y = self._api.vehicle.getPosition(veh_id)
        return x, y, 90.0 - self._api.vehicle.getAngle(veh_id)

    def lane_position(self, veh_id: str) -> tuple[str, float]:
        """(lane id, [m] position of the front along it), as SUMO has them."""
        return self._api.vehicle.getLaneID(veh_id), self._api.vehicle.getLanePosition(veh_id)

    def distance_driven(self, veh_id: str) -> float:
        """[m] odometer since insertion; route position = depart position + this."""
        return self._api.vehicle.getDistance(veh_id)

    # --- helpers ---------------------------------------------------------------------------
    def _require(self) -> None:
        if not self._started:
            raise SimulationError("the SUMO session is not started")

    def error(self, message: str) -> SimulationError:
        return SimulationError(
            f"scenario {self.geometry.name!r}, step {self.step_index}: {message}"
        )
