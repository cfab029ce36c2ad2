"""`IntersectionEnv`: the gymnasium environment the DQN learns in.

One `step(action)` is one decision: the controller (MPC or SM) runs every SUMO step for
`decision_steps` steps under that action, or until the episode ends. Collision and success are
`terminated`; so is the 25 s timeout by default (the paper: "three states that terminate an
episode: success, failure, and timeout", worth +0.5). With `timeout_terminal = False` a timeout
is `truncated` instead, and a learner bootstraps through it. Reward: env/reward.py.
`info` carries the outcome, p_crash, p_comf, the MPC solve times and the action mask (int8, as
gymnasium's `Discrete.sample(mask=...)` wants it; also `action_masks()`, for sb3-contrib), and
on the last step of an episode `is_success` (bool), the key SB3's Monitor, EvalCallback and
success-rate logging read.

Actions the mask forbids (follow an empty car slot): with `invalid_action = "take_way"` (the
default, Tram et al. 2018) take way is executed instead, `RewardConfig.invalid_action` is added
and `info["invalid_action"]` is True, so unmasked algorithms can train; with `"raise"` such an
action raises `ControllerError`. An action outside 0..5 always raises. With `infeasible_mask`
(beyond the paper, MPC ego) the mask also forbids the actions whose MPC problem is infeasible at
decision time, unless all are (`MPCEgo.feasibility`; then, with `infeasible_fallback =
"least_violation"`, all but the one whose plan violates its bounds least); such an action, if
chosen anyway, is executed as it is: the mask tells the agent, it does not overrule it.

With `sumo.outputs` (e.g. ("tripinfo", "fcd", "collision")) SUMO writes its own output files
for every episode into `sumo.output_dir`, named by `reset(options={"episode": K})` as
episode_K.KIND.xml (without the option, by the env's count of resets).

SUMO starts at the first `reset()`, not in `__init__`, and `close()` releases it (idempotent):
an env that was built but never reset holds nothing. libsumo allows one simulation per
process: a second running env in the same process runs over TraCI, the same simulation but
several times slower (a RuntimeWarning says so once); for speed use one env per process.
"""

from dataclasses import dataclass, field, is_dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from rlmpc_sumo.config import to_dict, with_overrides
from rlmpc_sumo.control.constraints import (
    FOLLOW_0,
    N_ACTIONS,
    N_SLOTS,
    TAKE_WAY,
    CarPrediction,
    ConstraintConfig,
)
from rlmpc_sumo.control.ego_controllers import (
    CONTROLLERS,
    ControlInput,
    MPCEgo,
    SMEgo,
    SMEgoConfig,
    check_action,
)
from rlmpc_sumo.control.mpc import MPCConfig, check_braking_rule
from rlmpc_sumo.env.car_history import CarHistories
from rlmpc_sumo.env.observation import (
    ObservationConfig,
    action_mask,
    car_slots,
    n_features,
    observe,
)
from rlmpc_sumo.env.reward import RewardConfig, shaping_reward, terminal_reward
from rlmpc_sumo.errors import ConfigError, SimulationError
from rlmpc_sumo.prediction import PredictionConfig, make_predictor
from rlmpc_sumo.prediction.decision import predict_decision
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.sim.cosim import CoSimulation, EpisodeConfig, Outcome
from rlmpc_sumo.sim.sumo_session import SumoConfig, check_outputs, episode_output_name
from rlmpc_sumo.sim.traffic import TrafficConfig
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.view.render_modes import available_render_modes, check_render_mode
from rlmpc_sumo.view.trace import step_record

ACTION_NAMES = ("take_way", "give_way", "follow_1", "follow_2", "follow_3", "follow_4")


@dataclass
class EnvConfig:
    """Everything that defines the decision problem."""

    scenario: str = "single"  # scenario name, family ("double") or .toml path
    controller: str = "mpc"  # ego controller: "mpc" or "sm"
    decision_steps: int = 6  # SUMO steps per DQN decision (6 x 33 ms ~ 0.2 s; stand-in)
    timeout_terminal: bool = True  # a timeout is a terminal state (paper); False: truncation
    invalid_action: str = "take_way"  # a masked action: "take_way" is executed (Tram 2018) with
    # RewardConfig.invalid_action added, or "raise" (ControllerError)
    infeasible_mask: bool = False  # the mask also forbids actions whose MPC problem is
    # infeasible at decision time, unless all are (beyond the paper; MPC ego only)
    infeasible_fallback: str = "all"  # infeasible_mask, every allowed action infeasible: "all"
    # stay allowed, or only the "least_violation" one (the least total bound violation)
    sumo: SumoConfig = field(default_factory=SumoConfig)  # SUMO options
    traffic: TrafficConfig = field(default_factory=TrafficConfig)  # background cars
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)  # spawning and ending
    observation: ObservationConfig = field(default_factory=ObservationConfig)  # normalisation
    reward: RewardConfig = field(default_factory=RewardConfig)  # terminal rewards, shaping
    mpc: MPCConfig = field(default_factory=MPCConfig)  # MPC ego
    constraints: ConstraintConfig = field(default_factory=ConstraintConfig)  # MPC bounds
    sm_ego: SMEgoConfig = field(default_factory=SMEgoConfig)  # SM ego (baseline)
    prediction: PredictionConfig = field(default_factory=PredictionConfig)  # the crossing
    # cars' predicted zone occupancy the MPC's bounds come from (here constant velocity, the
    # paper's; the default preset's: env/chosen.py; docs/design.md "Prediction"); the SM ego,
    # which has no MPC, never reads it

    # configs saved before these fields existed ran with these values (config.from_dict); each
    # entry is kept for the committed runs whose saved config lacks the key
    LEGACY_VALUES: ClassVar[dict] = {
        # a timeout truncates: the first results (full_e10000, reduced_s123_e1500,
        # crossing_reading_e10000)
        "timeout_terminal": False,
        # those and the early learner ablations (base ... ttc3, ttc3_period05)
        "invalid_action": "raise",
    }


INVALID_ACTION_MODES = ("take_way", "raise")
INFEASIBLE_FALLBACKS = ("all", "least_violation")


def validate_config(cfg: EnvConfig) -> None:
    """Raise ConfigError for values no env can run with (checked before processes start)."""
    if cfg.controller not in CONTROLLERS:
        raise ConfigError(
            f"unknown controller {cfg.controller!r}; choose from {', '.join(CONTROLLERS)}"
        )
    if cfg.invalid_action not in INVALID_ACTION_MODES:
        raise ConfigError(
            f"unknown invalid_action {cfg.invalid_action!r}; choose from "
            f"{', '.join(INVALID_ACTION_MODES)}"
        )
    if cfg.infeasible_mask and cfg.controller != "mpc":
        raise ConfigError("infeasible_mask needs the MPC ego (controller = 'mpc')")
    if cfg.controller == "mpc":  # the SM ego never runs the MPC: its mpc settings (and its
        check_braking_rule(cfg.mpc)  # prediction, which binds only the MPC) are a record
    if cfg.infeasible_fallback not in INFEASIBLE_FALLBACKS:
        raise ConfigError(
            f"unknown infeasible_fallback {cfg.infeasible_fallback!r}; choose from "
            f"{', '.join(INFEASIBLE_FALLBACKS)}"
        )
    if cfg.infeasible_fallback != "all" and not cfg.infeasible_mask:
        raise ConfigError(
            f"infeasible_fallback = {cfg.infeasible_fallback!r} needs infeasible_mask = true"
        )
    _check_start_limits(cfg)
    if cfg.decision_steps < 1:
        raise ConfigError(f"decision_steps must be >= 1, got {cfg.decision_steps}")
    check_outputs(cfg.sumo.outputs)
    if abs(cfg.mpc.dt_s - cfg.sumo.step_length_s) > 1e-12:
        raise ConfigError(
            f"MPC step {cfg.mpc.dt_s} s must equal the SUMO step {cfg.sumo.step_length_s} s"
        )


SPAWN_FRAMES = ("crossing", "route_start")


def _check_start_limits(cfg: EnvConfig) -> None:
    """Feasible starts must stop as the MPC can, and background cars as their SM law can."""
    ep, traffic = cfg.episode, cfg.traffic
    if ep.feasible_start and cfg.controller == "mpc":
        mpc = (cfg.mpc.a_min_mps2, cfg.mpc.j_max_mps3)
        if (ep.start_a_min_mps2, ep.start_j_max_mps3) != mpc:
            raise ConfigError(
                f"episode.start_a_min_mps2 / start_j_max_mps3 ({ep.start_a_min_mps2}, "
                f"{ep.start_j_max_mps3}) must equal the MPC's a_min_mps2 / j_max_mps3 {mpc}: "
                "feasible starts are those the MPC can stop from"
            )
    if traffic.feasible_start and traffic.sm.brake_envelope_mps2 <= 0.0:
        raise ConfigError(
            "traffic.feasible_start needs traffic.sm.brake_envelope_mps2 > 0 (e.g. 2.5): the "
            "paper's SM law overshoots a stop from above about 22 m/s at any distance"
        )


def _approaches(spec, geometry) -> list[float]:
    """[m] the ego's and each crossing road's length before its crossing point: from the spec
    of a generated scenario; on an own network the route's length before the junction
    (spawns count from there, on any edge of the route; scenarios generate checked that it
    holds a car 10 m before the junction)."""
    if geometry.any_angle:  # spawn distances count from each junction's start there
        first = geometry.crossings[0]
        ego = first.p_cross_ego_m - first.delta_ego_m
        return [ego] + [c.p_cross_own_m - c.delta_own_m for c in geometry.crossings]
    return [spec.ego.approach_m] + [c.approach_m for c in spec.crossings]


def _check_spawn_fits(spec, geometry, cfg: EnvConfig) -> None:
    """Every spawn must put a whole car on its approach road, before the crossing point."""
    ego = ("ego", cfg.episode.ego_spawn_distance_m, cfg.episode.spawn_measured_from)
    cars = ("background car", cfg.traffic.spawn_distance_m, cfg.traffic.spawn_measured_from)
    ego_approach, *car_approaches = _approaches(spec, geometry)
    roads = [(ego, ego_approach)] + [(cars, a) for a in car_approaches]
    for (who, (lo, hi), frame), approach in roads:
        if frame not in SPAWN_FRAMES:
            raise ConfigError(
                f"{who} spawn_measured_from must be one of {', '.join(SPAWN_FRAMES)}, got {frame!r}"
            )
        near, far = (lo, hi) if frame == "crossing" else (approach - hi, approach - lo)
        if not 0.0 < near <= far <= approach - CAR_LENGTH_M:
            raise ConfigError(
                f"scenario {spec.name}: {who} spawn range {lo}-{hi} m (from the {frame}) "
                f"puts cars {near:g}-{far:g} m before the crossing point, outside "
                f"(0, {approach - CAR_LENGTH_M:g}] m of its {approach:g} m approach road"
            )


def _with_keywords(cfg: EnvConfig, overrides: dict) -> EnvConfig:
    """`cfg` with keyword overrides; an unknown key or a bad value is a ConfigError naming it."""
    if not overrides:
        return cfg
    plain = {k: to_dict(v) if is_dataclass(v) else v for k, v in overrides.items()}
    return with_overrides(cfg, plain, "IntersectionEnv keywords")


class IntersectionEnv(gym.Env):
    """Decide when to drive: Discrete(6) actions over four observed cars."""

    # "human" is declared only where a window can open (gymnasium's check_env tries each mode)
    metadata = {"render_modes": available_render_modes(), "render_fps": 5}
    # infeasible_mask by one full solve per allowed action (`MPCEgo.feasibility`), the way
    # before feasibility certificates (`MPCEgo.feasible_actions`, the same mask): for the test
    # that compares the two (tests/sumo/test_mask_certificates.py)
    full_solve_mask: ClassVar[bool] = False

    def __init__(
        self, config: EnvConfig | None = None, render_mode: str | None = None, **overrides
    ):
        """`config` (default `EnvConfig()`; `gym.make` starts from a preset instead,
        presets.make_env) with the keyword `overrides` on top: nested settings as dicts of
        their keys (``observation={"time_to_cross": True}``) or as dataclasses."""
        self.cfg = _with_keywords(config or EnvConfig(), overrides)
        validate_config(self.cfg)
        self.render_mode = check_render_mode(render_mode)
        self.show_intentions = True  # render: colour background cars by their true intention
        self.trace: list[dict] | None = None  # a list: every control step appends a record
        self.last_action: int | None = None
        self.last_control = None  # the last ControlOutput (the MPC plan and bounds, for views)
        self.scenarios = load_scenarios(self.cfg.scenario)
        for spec, geometry in self.scenarios:
            _check_spawn_fits(spec, geometry, self.cfg)
            limit = geometry.ego_speed_limit_mps(self.cfg.episode.network_speed_limit)
            if self.cfg.controller == "mpc" and limit > self.cfg.mpc.v_max_mps:
                raise ConfigError(
                    f"scenario {spec.name}: speed limit {limit:g} "
                    f"m/s exceeds the MPC's v_max {self.cfg.mpc.v_max_mps} m/s"
                )
        self.observation_space = gym.spaces.Box(
            -1.0, 1.0, (N_SLOTS, n_features(self.cfg.observation)), np.float32
        )
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.sim = CoSimulation(
            self.scenarios[0][1], self.cfg.sumo, self.cfg.traffic, self.cfg.episode
        )
        self._controllers = {}
        self.scenario_spec = None
        self.slots = []
        self._mask = np.ones(N_ACTIONS, dtype=bool)
        self.stats = EpisodeStats()
        self._predictor = self._histories = None  # constant velocity or the SM ego: neither
        if self.cfg.controller == "mpc" and not self.cfg.prediction.is_constant_velocity:
            self._predictor = make_predictor(self.cfg.prediction)
            dt = self.cfg.sumo.step_length_s
            self._histories = CarHistories(
                self.cfg.prediction.history_s, dt, self.cfg.constraints.margin_m
            )
        self._decision_prediction = None  # the slot cars' prediction made at this decision
        self._aged = {}  # age -> that prediction read then (one age kept)

    # --- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        spec_index = int(rng.integers(len(self.scenarios)))
        self.scenario_spec, geometry = self.scenarios[spec_index]
        episode = (options or {}).get("episode")
        name = None if episode is None else episode_output_name(int(episode))
        self.sim.reset(rng, geometry=geometry, output_name=name)
        if self._histories is not None:
            self._histories.clear()
            self._histories.note(self.sim)
        self._decision_prediction = None
        self.controller = self._controller_for(geometry)
        self.controller.reset()
        self.slots = car_slots(self.sim)
        self.stats = EpisodeStats()
        self.last_action, self.last_control = None, None
        if self.trace is not None:
            self.trace.clear()
        self._mask = self._decision_mask()
        return self._observe(), self._info(0.0, 0.0, [])

    def step(self, action):
        if self.sim.ego is None:
            raise SimulationError("call reset() before step()")
        if self.sim.outcome is not Outcome.RUNNING:
            raise SimulationError(f"the episode has ended ({self.sim.outcome}); call reset()")
        action, invalid = self._executed_action(action)
        switched = self.last_action is not None and action != self.last_action
        self.stats.actions.append(action)
        self.last_action = action
        # The slots seen at decision time stay the controller's view for the whole decision: a
        # car that leaves the network meanwhile is past its crossing and constrains nothing.
        decided_on = self.slots
        p_crash, p_comf, solve_times = 0.0, 0.0, []
        steps = 0
        while steps < self.cfg.decision_steps and self.sim.outcome is Outcome.RUNNING:
            out = self.controller.control(self._control_input(decided_on, steps), action)
            p_crash = max(p_crash, out.p_crash)
            p_comf += out.p_comf
            if self.cfg.controller == "mpc":
                solve_times.append(out.solve_time_s)
                self.stats.record_solve(out)
            self.last_control = out
            if self.trace is not None:
                self.trace.append(self._trace_row(action, out, decided_on, steps))
            self.sim.step(out.jerk_mps3)
            if self._histories is not None:
                self._histories.note(self.sim)
            steps += 1
        self.slots = car_slots(self.sim)
        self._decision_prediction = None
        self._mask = self._decision_mask()
        p_comf /= steps
        reward = shaping_reward(
            self.cfg.reward, p_crash, p_comf, steps * self.sim.dt_s, self.cfg.episode.timeout_s
        )
        outcome = self.sim.outcome
        reward += terminal_reward(self.cfg.reward, outcome)
        reward += self.cfg.reward.invalid_action if invalid else 0.0
        reward -= self.cfg.reward.switch_cost if switched else 0.0
        timeout = outcome is Outcome.TIMEOUT
        terminated = outcome in (Outcome.SUCCESS, Outcome.COLLISION) or (
            timeout and self.cfg.timeout_terminal
        )
        truncated = timeout and not self.cfg.timeout_terminal
        self.stats.p_crash_decisions += int(p_crash > 0)
        return (
            self._observe(),
            float(reward),
            terminated,
            truncated,
            self._info(p_crash, p_comf, solve_times, invalid),
        )

    def render(self):
        """rgb_array: a top-down frame, uint8 (600, 800, 3); human: the same in a window."""
        if self.render_mode is None:
            raise ConfigError(
                "render() needs a render mode: IntersectionEnv(render_mode='rgb_array') or "
                "gym.make(..., render_mode='rgb_array')"
            )
        if self.sim.ego is None:
            raise SimulationError("call reset() before render()")
        from rlmpc_sumo.view.frame import draw_frame, show_frame  # matplotlib: only to render

        frame = draw_frame(self)
        if self.render_mode == "human":
            show_frame(frame)
            return None
        return frame

    def action_masks(self) -> np.ndarray:
        """int8 (6,): 1 where the action is allowed now."""
        return self._mask.astype(np.int8)

    def close(self) -> None:
        """Stop SUMO (idempotent; the env can be reset again afterwards)."""
        self.sim.close()

    def __del__(self):
        # a dropped env must not keep the process's only libsumo session
        sim = getattr(self, "sim", None)
        if sim is not None:
            try:
                sim.close()
            except Exception:  # interpreter shutdown: libsumo may be gone already
                pass

    # --- helpers ---------------------------------------------------------------------------
    def _executed_action(self, action) -> tuple[int, bool]:
        """(action to execute, whether the requested one was masked and replaced)."""
        if self.cfg.invalid_action == "take_way" and _is_int(action):
            a = int(action)
            if FOLLOW_0 <= a < N_ACTIONS and self.slots[a - FOLLOW_0] is None:
                return TAKE_WAY, True
        return check_action(action, self.slots), False

    def _decision_mask(self) -> np.ndarray:
        """The next decision's mask: follow j only if slot j holds a car; with
        `infeasible_mask` also only actions whose MPC problem is feasible now; if none is, all
        allowed actions (`infeasible_fallback = "all"`) or the one of least violation."""
        mask = action_mask(self.slots)
        if not self.cfg.infeasible_mask or self.sim.outcome is not Outcome.RUNNING:
            return mask
        now = self._control_input(self.slots)
        if self.full_solve_mask:
            answers = [
                self.controller.feasibility(now, a) if ok else (False, np.inf)
                for a, ok in enumerate(mask)
            ]
        else:
            answers = self.controller.feasible_actions(now, mask, self._violations_read())
        feasible = np.array([ok for ok, _ in answers])
        if not feasible.any():
            self.stats.infeasible_all += 1
            return self.fallback_mask(mask, np.array([violation for _, violation in answers]))
        self.stats.infeasible_masked += int((feasible != mask).any())
        return feasible

    def _violations_read(self) -> bool:
        """Whether the fallback reads the actions' violations: "least_violation", or a
        subclass's own `fallback_mask` ("all" here reads none: the mask needs p_crash only)."""
        own = type(self).fallback_mask is IntersectionEnv.fallback_mask
        return self.cfg.infeasible_fallback != "all" or not own

    def fallback_mask(self, mask: np.ndarray, violations_m: np.ndarray) -> np.ndarray:
        """The mask when no allowed action is feasible, from each action's total bound
        violation [m] (inf where not allowed): all allowed actions, or the least-violation one.
        The extension point for other fallbacks: a subclass may override it
        (scripts/studies/fallback_study.py does; `len(self.stats.actions)` is then the index of
        the decision being made)."""
        if self.cfg.infeasible_fallback == "least_violation":
            least = np.zeros_like(mask)
            least[int(np.argmin(violations_m))] = True
            return least
        return mask

    def _control_input(self, slots: list, age: int = 0) -> ControlInput:
        """`control_input` with, beyond constant velocity, the slot cars' predictions made at
        this decision read `age` control steps after it (prediction/decision.py)."""
        if self._predictor is None:
            return control_input(self.sim, slots)
        if self._decision_prediction is None:  # once per decision: the mask's probes reuse it
            cars = [c for c in slots if c is not None]
            histories = [self._histories.history(c) for c in cars]
            self._aged = {}
            self._decision_prediction = predict_decision(
                self._predictor, histories, self.cfg.mpc.horizon, self.cfg.decision_steps,
                self.sim.dt_s, self._pass_times(cars),
            )  # fmt: skip
        if age not in self._aged:  # the same objects for the mask and the first step
            self._aged = {age: self._decision_prediction.at(age)}
        preds = iter(self._aged[age])
        per_slot = [None if c is None else next(preds) for c in slots]
        return control_input(self.sim, slots, per_slot, self.cfg.prediction.mode_threshold)

    def _trace_row(self, action: int, out, slots: list, age: int) -> dict:
        """The trace's row of this control step, with the predicted windows it was bound by."""
        predictions = None
        if self._predictor is not None and age in self._aged:
            cars = [c for c in slots if c is not None]
            predictions = {c.veh_id: p for c, p in zip(cars, self._aged[age], strict=True)}
        decision = len(self.stats.actions) - 1
        threshold = self.cfg.prediction.mode_threshold
        return step_record(self.sim, action, out, decision, predictions, threshold)

    def _pass_times(self, cars: list) -> list[float]:
        """[s] when the ego will have passed each car's crossing, as the predictions assume: 0
        once it has, else never (inf). A car that waits for the ego then waits over the whole
        horizon and binds nothing, as a standing car under constant velocity; the plan's pass
        time (tried) predicts it to go just after the ego passes, and a held give way then
        waits for a car that waits for it (docs/design.md "Prediction")."""
        return [0.0 if self.sim.ego_passed(c.crossing.index) else np.inf for c in cars]

    def _controller_for(self, geometry):
        """One controller per speed reference: scenarios of a family share its solver setup
        (the QP's matrices do not depend on the road geometry, only its bounds do)."""
        v_ref = geometry.ego_speed_limit_mps(self.cfg.episode.network_speed_limit)
        if v_ref not in self._controllers:
            if self.cfg.controller == "mpc":
                self._controllers[v_ref] = MPCEgo(self.cfg.mpc, self.cfg.constraints, v_ref)
            else:
                self._controllers[v_ref] = SMEgo(self.cfg.sm_ego, v_ref, self.sim.dt_s)
        return self._controllers[v_ref]

    def _observe(self) -> np.ndarray:
        return observe(self.sim, self.cfg.observation, self.slots, self.last_action)

    def _info(
        self, p_crash: float, p_comf: float, solve_times: list[float], invalid: bool = False
    ) -> dict:
        info = {
            "outcome": self.sim.outcome.value,
            "p_crash": p_crash,
            "p_comf": p_comf,
            "solve_time_s": WallTime(max(solve_times, default=0.0)),
            "action_mask": self.action_masks(),
            "time_s": self.sim.time_s,
            "invalid_action": invalid,
            "bg_overlaps": self.sim.bg_overlaps,  # pairs of background cars that overlapped
        }
        if self.sim.outcome is not Outcome.RUNNING:  # SB3 reads it only when an episode ends
            info["is_success"] = self.sim.outcome is Outcome.SUCCESS
        return info


def _is_int(x) -> bool:
    return hasattr(x, "__index__") and not isinstance(x, bool)


class WallTime(float):
    """[s] a measured wall time. It differs between identical runs, so it compares equal to
    any other WallTime: two episodes with the same seed and actions have equal infos."""

    def __eq__(self, other):
        return isinstance(other, WallTime) or float.__eq__(self, other)

    __hash__ = float.__hash__


@dataclass
class EpisodeStats:
    """Per-episode counters for the records (actions, infeasibility, fallbacks, solve times)."""

    actions: list[int] = field(default_factory=list)
    p_crash_decisions: int = 0  # decisions during which any MPC step had p_crash = 1
    p_crash_steps: int = 0  # control steps with p_crash = 1
    infeasible_masked: int = 0  # decisions at which `infeasible_mask` forbade some action
    infeasible_all: int = 0  # decisions at which every allowed action was infeasible (the mask
    # then allows them all, or the least-violation one): under the MPC's predictions no action
    # could avoid a violation
    fallbacks: int = 0  # control steps on the MPC's safe fallback
    solve_times_s: list[float] = field(default_factory=list)
    solves: list[int] = field(default_factory=list)  # p_crash-rule solves per control step
    undecided: int = 0  # control steps whose MPC solves ran out undecided (p_crash = 0 without
    # a plan shown to stop in time; `MPCResult.undecided`)

    def record_solve(self, out) -> None:
        self.p_crash_steps += int(out.p_crash > 0)
        self.fallbacks += int(out.fallback)
        self.solve_times_s.append(out.solve_time_s)
        self.solves.append(out.solves)
        self.undecided += int(out.undecided)


def control_input(
    sim: CoSimulation, slots: list, predictions: list | None = None, mode_threshold: float = 0.1
) -> ControlInput:
    """The controller's view now: the ego's state, the slot cars (their current distances and
    speeds: constant velocity; with `predictions`, one ZonePrediction or None per slot, whose
    modes of probability >= `mode_threshold` bind instead), the next uncleared intersection."""
    own = sim.geometry.any_angle  # own networks: each car's measured conflict zone
    preds = predictions or [None] * len(slots)
    cars = [
        None
        if c is None
        else CarPrediction(
            c.crossing.p_cross_ego_m,
            c.dist_to_cross_m,
            c.speed_mps,
            c.crossing.zone_m if own else None,
            c.crossing.kind,
            pred,
            mode_threshold,
        )
        for c, pred in zip(slots, preds, strict=True)
    ]
    ahead = [c for c in sim.geometry.crossings if not sim.ego_passed(c.index)]
    junction = ahead[0].p_cross_ego_m - ahead[0].delta_ego_m if ahead else None
    return ControlInput(sim.ego.state, cars, junction)
