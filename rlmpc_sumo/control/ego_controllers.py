"""Action -> ego jerk: the two ego controllers behind the DQN's decisions.

A controller sees a `ControlInput` (the ego's state, constant-velocity predictions of the cars
in the observation's slots, where the next intersection starts), never the simulation: the env
builds the input from the co-simulation (`control_input`), and a test can build it by hand.

- `MPCEgo`: constant-velocity predictions -> the action's position bounds (constraints.py) ->
  OSQP plan (mpc.py); applies the plan's first jerk.
- `SMEgo`: the paper's sliding-mode agent (Tram 2018) with per-action targets:
  take way = the P law alone at v_max; give way = stop at the start of the nearest intersection
  the ego has not cleared; follow car j = car j mapped onto the ego path (the ego's crossing
  point for j minus j's distance to it), followed at j's speed with the SM follow gap.
  Its acceleration command is reached in one step (the SM agent is not jerk-limited).

Both return a `ControlOutput`; only the MPC fills p_crash, p_comf and the solve time.
"""

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from rlmpc_sumo.control.constraints import (
    FOLLOW_0,
    GIVE_WAY,
    N_ACTIONS,
    TAKE_WAY,
    CarPrediction,
    ConstraintBuilder,
    ConstraintConfig,
)
from rlmpc_sumo.control.feasibility import Certifier, certificates_apply
from rlmpc_sumo.control.mpc import MPCConfig, MPCController
from rlmpc_sumo.control.scripted import accel_to_jerk
from rlmpc_sumo.errors import ControllerError
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.vehicle.kinematics import EgoState
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig, follow_target, sm_command

CONTROLLERS = ("mpc", "sm")


@dataclass(frozen=True)
class ControlInput:
    """What a controller knows at one SUMO step."""

    ego: EgoState  # the ego's measured state (front bumper along its route)
    cars: list[CarPrediction | None]  # the observation's car slots (None: empty slot)
    junction_start_m: float | None  # [m] where the nearest intersection the ego has not
    # cleared starts on its route (None: all cleared)


@dataclass
class ControlOutput:
    """What one control step produced."""

    jerk_mps3: float  # [m/s^3] command for the ego model
    p_crash: float = 0.0  # 1 if the action's constraints could not be met (MPC only)
    p_comf: float = 0.0  # comfort cost of the plan in [0, 1] (MPC only)
    solve_time_s: float = 0.0  # [s] MPC solve time, all solver calls (MPC only)
    fallback: bool = False  # the MPC used its safe fallback instead of a solution
    plan_positions_m: np.ndarray | None = None  # [m] MPC plan p_0..p_N (MPC only; for views)
    lower_m: np.ndarray | None = None  # [m] the action's lower position bounds k = 0..N (MPC)
    upper_m: np.ndarray | None = None  # [m] the action's upper position bounds k = 0..N (MPC)
    solves: int = 0  # MPC p_crash-rule solves this step (terminal_braking: up to tangent_iters)
    undecided: bool = False  # the MPC's solves ran out undecided (`MPCResult.undecided`)


@dataclass
class SMEgoConfig:
    """The sliding-mode ego (baseline)."""

    stop_margin_m: float = 0.5  # [m] give way: front stops this far before the intersection
    jerk_limit_mps3: float = 1000.0  # [m/s^3] effectively none: the SM agent commands accel
    sm: SlidingModeConfig = field(default_factory=SlidingModeConfig)  # law and gains


def check_action(action, slots: list) -> int:
    """The action as an int, or a ControllerError saying why it cannot be executed."""
    if isinstance(action, bool) or not hasattr(action, "__index__"):
        raise ControllerError(f"action must be an integer in [0, {N_ACTIONS - 1}], got {action!r}")
    action = int(action)
    if not 0 <= action < N_ACTIONS:
        raise ControllerError(f"action {action} out of range [0, {N_ACTIONS - 1}]")
    if action >= FOLLOW_0 and slots[action - FOLLOW_0] is None:
        raise ControllerError(
            f"action {action} follows car slot {action - FOLLOW_0}, which is "
            "empty; use the env's action mask"
        )
    return action


class MPCEgo:
    """The paper's MPC agent."""

    def __init__(self, mpc_cfg: MPCConfig, constraint_cfg: ConstraintConfig, v_ref_mps: float):
        if v_ref_mps > mpc_cfg.v_max_mps:
            raise ControllerError(
                f"speed reference {v_ref_mps} m/s exceeds the MPC's v_max {mpc_cfg.v_max_mps} m/s"
            )
        self.mpc = MPCController(mpc_cfg, v_ref_mps)
        self.builder = ConstraintBuilder(constraint_cfg, mpc_cfg.horizon, mpc_cfg.dt_s)
        self._probe: MPCController | None = None  # what-if solves (`feasible`), built on use
        self.mask_counts: Counter = Counter()  # `feasible_actions`: answers by how they came
        self._memo_key, self._memo = None, {}  # `bounds` of the last inputs, by action

    def reset(self) -> None:
        self.mpc.reset()

    def bounds(self, inp: ControlInput, action: int) -> tuple[np.ndarray, np.ndarray]:
        """The action's position bounds (`ConstraintBuilder.bounds`), kept for the inputs they
        were built from: the mask builds them at the state where the decision's first control
        step then drives (the same inputs, so the same arrays; no one writes into them)."""
        key = (inp.ego.position_m, tuple(inp.cars))
        if key != self._memo_key:
            self._memo_key, self._memo = key, {}
        if action not in self._memo:
            self._memo[action] = self.builder.bounds(action, inp.ego.position_m, inp.cars)
        return self._memo[action]

    def feasibility(self, inp: ControlInput, action: int) -> tuple[bool, float]:
        """Whether the action's problem from the ego's current state meets its bounds (p_crash
        = 0), and its plan's total bound violation [m] (0 when feasible; when not, the least
        the car can do under the MPC's predictions). A second controller solves it from a cold
        start, so the driving controller keeps its warm start and an unmasked episode drives
        exactly as without the question."""
        probe = self._probe_controller()
        probe.reset()
        lower, upper = self.bounds(inp, action)
        res = probe.solve(inp.ego.as_array(), lower, upper)
        return res.p_crash == 0.0, res.violation_m

    def feasible_actions(self, inp: ControlInput, allowed) -> list[tuple[bool, float]]:
        """`feasibility` of each allowed action ((False, inf) where not allowed): the same
        mask at less cost. An action is feasible without a solve where a plan certifies it
        (feasibility.py: the driving plan one step on, the hardest braking and acceleration,
        the plans solved so far at this decision); actions with the same bounds share one
        solve (a reset probe's solve depends on nothing else); and once an action is known
        feasible the others' violations are never read (the mask falls back on them only when
        none is), so their solves stop where p_crash = 1 is decided
        (`MPCController.is_feasible`). Until then each solve is `feasibility`'s, violation
        included. A certified action's violation reads 0.0 (a solved feasible one's is at most
        ``feasibility_tol_m`` per step), a decided one's nan (not computed). `mask_counts`
        counts the answers by how they came."""
        if not certificates_apply(self.mpc.cfg):
            return [
                self.feasibility(inp, a) if ok else (False, np.inf) for a, ok in enumerate(allowed)
            ]
        x0 = inp.ego.as_array()
        cert = Certifier(self.mpc, x0)
        cert.add(self.mpc.last_plan_jerks(shift=1))  # the plan the ego drives, one step on
        cert.add_extremes()
        bounds = {a: self.bounds(inp, a) for a, ok in enumerate(allowed) if ok}
        answers = [(False, np.inf)] * len(allowed)
        for a, (lower, upper) in bounds.items():
            if cert.certifies(lower, upper):
                answers[a] = (True, 0.0)
        solved = {}  # the answers of the solves so far, by the bounds they solved
        for a, (lower, upper) in bounds.items():
            key = lower.tobytes() + upper.tobytes()
            if answers[a][0] or cert.certifies(lower, upper):  # (a plan solved since)
                answers[a], how = (True, 0.0), "certified"
            elif key in solved:
                answers[a], how = solved[key], "repeated"
            else:
                answers[a], how = self._probe_answer(x0, lower, upper, any(ok for ok, _ in answers))
                solved[key] = answers[a]
                cert.add(self._probe.last_plan_jerks())
            self.mask_counts[how] += 1
        return answers

    def _probe_answer(self, x0, lower, upper, decide_only: bool) -> tuple[tuple[bool, float], str]:
        """(`feasibility`'s answer, "solved"), or with `decide_only` ((p_crash == 0, nan),
        "decided")."""
        probe = self._probe_controller()
        probe.reset()
        if decide_only:
            return (probe.is_feasible(x0, lower, upper), np.nan), "decided"
        res = probe.solve(x0, lower, upper)
        return (res.p_crash == 0.0, res.violation_m), "solved"

    def _probe_controller(self) -> MPCController:
        if self._probe is None:
            self._probe = MPCController(self.mpc.cfg, self.mpc.v_ref_mps)
        return self._probe

    def control(self, inp: ControlInput, action: int) -> ControlOutput:
        lower, upper = self.bounds(inp, action)
        res = self.mpc.solve(inp.ego.as_array(), lower, upper)
        return ControlOutput(
            res.jerk_mps3,
            res.p_crash,
            res.p_comf,
            res.solve_time_s,
            res.fallback,
            res.positions_m,
            lower,
            upper,
            res.solves,
            res.undecided,
        )


class SMEgo:
    """The paper's sliding-mode agent (baseline)."""

    def __init__(self, cfg: SMEgoConfig, v_max_mps: float, dt_s: float):
        self.cfg, self.v_max_mps, self.dt_s = cfg, v_max_mps, dt_s

    def reset(self) -> None:
        pass

    def accel(self, inp: ControlInput, action: int) -> float:
        ego, cfg = inp.ego, self.cfg
        if action == TAKE_WAY:
            return sm_command(cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps)
        if action == GIVE_WAY:
            if inp.junction_start_m is None:
                return sm_command(cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps)
            stop = inp.junction_start_m - cfg.stop_margin_m
            if ego.position_m > stop + 0.5:  # already inside: clear the intersection
                return sm_command(cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps)
            return sm_command(cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps, stop, 0.0)
        car = inp.cars[action - FOLLOW_0]
        virtual_front = car.p_cross_ego_m - car.dist_to_cross_m
        target = follow_target(cfg.sm, virtual_front - CAR_LENGTH_M, ego.speed_mps)
        return sm_command(
            cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps, target, car.speed_mps
        )

    def control(self, inp: ControlInput, action: int) -> ControlOutput:
        a_cmd = self.accel(inp, action)
        if inp.ego.speed_mps <= 0.0:
            a_cmd = max(a_cmd, 0.0)
        return ControlOutput(
            accel_to_jerk(a_cmd, inp.ego.accel_mps2, self.dt_s, self.cfg.jerk_limit_mps3)
        )
