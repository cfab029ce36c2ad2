"""Scripted ego profiles for the foundation checks: constant speed, constant acceleration, or
a stop before the first intersection. Each maps the ego state to a jerk command."""

from dataclasses import dataclass, field

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.vehicle.kinematics import EgoState
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig, sm_command

SCRIPTED_PROFILES = ("constant_speed", "constant_accel", "stop")


@dataclass
class ScriptedConfig:
    """Parameters of the scripted profiles."""

    accel_mps2: float = 1.0  # [m/s^2] constant_accel profile (until the speed limit)
    jerk_limit_mps3: float = 10.0  # [m/s^3] how fast the acceleration may change
    stop_margin_m: float = 0.5  # [m] stop profile: front stops this far before the junction
    sm: SlidingModeConfig = field(default_factory=SlidingModeConfig)  # stop profile law


def accel_to_jerk(a_cmd: float, a_now: float, dt_s: float, jerk_limit: float) -> float:
    """The jerk that reaches a_cmd in one step, within the jerk limit."""
    return max(-jerk_limit, min(jerk_limit, (a_cmd - a_now) / dt_s))


class ScriptedEgo:
    """A fixed profile; `stop_line_m` is the route position where the first junction starts."""

    def __init__(
        self, profile: str, cfg: ScriptedConfig, dt_s: float, v_max_mps: float, stop_line_m: float
    ):
        if profile not in SCRIPTED_PROFILES:
            raise ConfigError(
                f"unknown scripted profile {profile!r}; choose from {', '.join(SCRIPTED_PROFILES)}"
            )
        self.profile, self.cfg, self.dt_s = profile, cfg, dt_s
        self.v_max_mps, self.stop_line_m = v_max_mps, stop_line_m

    def jerk(self, ego: EgoState) -> float:
        if self.profile == "constant_speed":
            a_cmd = 0.0
        elif self.profile == "constant_accel":
            a_cmd = self.cfg.accel_mps2 if ego.speed_mps < self.v_max_mps else 0.0
        else:
            target = self.stop_line_m - self.cfg.stop_margin_m
            a_cmd = sm_command(
                self.cfg.sm, ego.position_m, ego.speed_mps, self.v_max_mps, target, 0.0
            )
            if ego.speed_mps <= 0.0:
                a_cmd = max(a_cmd, 0.0)
        return accel_to_jerk(a_cmd, ego.accel_mps2, self.dt_s, self.cfg.jerk_limit_mps3)
