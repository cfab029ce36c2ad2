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
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import libsumo

from rlmpc_sumo.errors import ConfigError, SimulationError
from rlmpc_sumo.scenario.geometry import ScenarioGeometry
from rlmpc_sumo.scenario.names import VTYPE_ID
from rlmpc_sumo.scenario.paths import RoutePath

SPEED_MODE_IGNORE_ALL = 32  # no safe speed, no accel/decel limits, no right of way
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

    # --- lifecycle -------------------------------------------------------------------------
    def _args(self) -> list[str]:
        return [
            "-c",
            str(self.geometry.sumocfg_file),
            "--step-length",
            f"{self.cfg.step_length_s}",
            "--seed",
            str(self.cfg.seed),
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
        self._held = {}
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
        try:
            self._api.load(self._args())
        except self._errors as exc:
            raise self.error(f"cannot load network: {exc}") from None
        self._lights_off()

    def open_outputs(self, name: str) -> None:
        """Start a new set of SUMO output files (SumoConfig.outputs) named `name`: the
        simulation is loaded afresh (time 0), which completes the previous set's files."""
        self._output_name = name
        Path(self.cfg.output_dir).mkdir(parents=True, exist_ok=True)
        if not self._started:
            self.start()
            return
        try:
            self._api.load(self._args())
        except self._errors as exc:
            raise self.error(f"cannot load the network for SUMO outputs: {exc}") from None
        self._lights_off()

    def close(self) -> None:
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
        self._held = {}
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
    ) -> None:
        """Queue a car with its front at depart_pos_m on the route; inserted at the next step.
        `lane` (own networks): the start lane's index; the car then never changes lanes.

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
            if where is None or where.lane_id == path.lane_ids[0]:  # the first edge: as always
                self._add(veh_id, route_id, "first" if lane is None else str(lane), depart_pos_m)
            else:
                self._add_later(veh_id, route_id, path, where)
            self._api.vehicle.setSpeedMode(veh_id, SPEED_MODE_IGNORE_ALL)
            if lane is not None or where is not None:
                self._api.vehicle.setLaneChangeMode(veh_id, LANE_CHANGE_MODE_NONE)
            if veh_id in self._held:  # on the network already: still until the step
                self._held[veh_id] = speed_mps
                self._api.vehicle.setSpeed(veh_id, 0.0)
            else:
                self._api.vehicle.setSpeed(veh_id, speed_mps)
        except self._errors as exc:
            raise self.error(f"cannot add car {veh_id!r} on {route_id!r}: {exc}") from None

    def _add(self, veh_id: str, route_id: str, depart_lane: str, depart_pos_m: float) -> None:
        self._api.vehicle.add(
            veh_id,
            route_id,
            typeID=VTYPE_ID,
            depart="now",
            departLane=depart_lane,
            departPos=f"{depart_pos_m:.9f}",
            departSpeed="0",
        )

    def _add_later(self, veh_id: str, route_id: str, path: RoutePath, where: "Departure"):
        """A car departing beyond its route's first edge: on the route's remaining edges (a
        route added once per load); on an internal lane, moved there (SUMO departs no car on
        an internal lane, but moveTo places one exactly, its odometer counting from there)."""
        trimmed = f"{route_id}@{where.edge_index}"
        if trimmed not in self._trimmed_routes:
            self._api.route.add(trimmed, list(path.edges[where.edge_index :]))
            self._trimmed_routes.add(trimmed)
        if not where.lane_id.startswith(":"):
            self._add(veh_id, trimmed, _lane_index(where.lane_id), where.lane_pos_m)
            return
        self._add(veh_id, trimmed, _lane_index(where.edge_lane_id), 0.0)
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
        try:
            self._api.simulationStep()
            for veh_id, speed_mps in held.items():
                self._api.vehicle.setSpeed(veh_id, speed_mps)
        except self._errors as exc:
            raise self.error(f"simulation step failed: {exc}") from None
        self.step_index += 1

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
