"""The sliding-mode (SM) speed law of Tram et al. 2018, used by background cars and the SM ego.

    x1 = p_target - p,  x2 = v_target - v,  sigma = c1*x1 + c2*x2
    a_sm = (c1*x2 + mu*sat(sigma / phi)) / c2        a_p = K*(v_set - v)
    a = clip(min(a_sm, a_p), a_min, a_max)

Sign reading: with x2 = v_target - v (so dx2/dt = -a), this a_sm gives d(sigma)/dt =
-mu*sat(sigma/phi): sigma is driven to 0, after which v = v_target + (c1/c2)*(p_target - p), an
exponential approach to the target at rate c1/c2. The paper prints -c1*x2, which is the same
law with x2 defined as v - v_target. sat() is sign() with a boundary layer phi, which removes
chattering (the paper's sign() makes the acceleration jump between +-mu/c2 every step).

Braking envelope (beyond the paper, ``brake_envelope_mps2 > 0``): on the linear surface
``v = v_target + (c1/c2) x1`` the car needs a deceleration of ``(c1/c2) (v - v_target)``, more
than ``|a_min|`` above ``v_target + |a_min| c2/c1`` (10 m/s with the default gains). Above that
speed the saturated law falls behind its surface and overshoots a stop target: from 80 m and
22 m/s the law first accelerates (the surface allows 40 m/s there), brakes at -5 m/s^2 from 50 m
and enters the intersection at 10 m/s. With the envelope the law also brakes with the constant
deceleration that reaches ``v_target`` at the target, ``(v^2 - v_target^2) / (2 x1)``, as soon as
that reaches ``brake_envelope_mps2``: the car then arrives on the linear surface at a speed it can
track, provided ``brake_envelope_mps2 <= |a_min| / 2`` (the envelope meets the surface where its
slope is ``|a_min|``).

Stopping: on the surface the approach to a stop target is exponential and never ends, so a car
that is within stop_capture_m of a stop target and slower than stop_capture_speed_mps brakes to
standstill (speed is clamped at 0: cars do not reverse).
"""

from dataclasses import dataclass


@dataclass
class SlidingModeConfig:
    """Gains of the SM law (unpublished in the paper; tuned here, see tests/test_sliding_mode)."""

    c1: float = 0.5  # [1/s] position weight; c1/c2 is the approach rate on the surface
    c2: float = 1.0  # [-] speed weight
    mu: float = 20.0  # [m/s^2 * c2] reaching gain: large, so far from the surface a_p rules
    boundary_layer: float = 4.0  # [m/s] width phi of the linear zone (reaching rate mu/phi)
    k_speed: float = 0.6  # [1/s] gain K of the proportional speed law a_p
    a_min_mps2: float = -5.0  # [m/s^2] paper's comfort bound
    a_max_mps2: float = 5.0  # [m/s^2]
    stop_capture_m: float = 1.0  # [m] within this distance of a stop target ...
    stop_capture_speed_mps: float = 1.0  # [m/s] ... and slower than this: brake to standstill
    follow_gap_m: float = 2.0  # [m] standstill gap (bumper to bumper) when following
    follow_time_gap_s: float = 1.0  # [s] extra gap per m/s of own speed when following
    brake_envelope_mps2: float = 0.0  # [m/s^2] brake towards a target once the constant
    # deceleration that reaches it gets this large (beyond the paper, module docstring); 0 = off


def _sat(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def sliding_mode_accel(
    cfg: SlidingModeConfig, p: float, v: float, p_target: float, v_target: float
) -> float:
    """a_sm: drive (p, v) onto the surface through (p_target, v_target). Unsaturated."""
    x1, x2 = p_target - p, v_target - v
    sigma = cfg.c1 * x1 + cfg.c2 * x2
    return (cfg.c1 * x2 + cfg.mu * _sat(sigma / cfg.boundary_layer)) / cfg.c2


def speed_accel(cfg: SlidingModeConfig, v: float, v_set: float) -> float:
    """a_p: proportional law towards the set speed."""
    return cfg.k_speed * (v_set - v)


def envelope_accel(cfg: SlidingModeConfig, p: float, v: float, p_target: float, v_target: float):
    """The braking envelope's command: -(v^2 - v_target^2) / (2 x1) once that deceleration
    reaches ``brake_envelope_mps2`` (and at or past the target while faster), else None."""
    b = cfg.brake_envelope_mps2
    if b <= 0.0 or v <= v_target:
        return None
    x1 = p_target - p
    if x1 <= 0.0:
        return cfg.a_min_mps2
    need = (v * v - v_target * v_target) / (2.0 * x1)
    return -need if need >= b else None


def saturate(cfg: SlidingModeConfig, a: float) -> float:
    return min(max(a, cfg.a_min_mps2), cfg.a_max_mps2)


def sm_command(
    cfg: SlidingModeConfig,
    p: float,
    v: float,
    v_set: float,
    p_target: float | None = None,
    v_target: float = 0.0,
) -> float:
    """The full law: min(a_sm, a_p), saturated; without a target it is the P law alone."""
    a = speed_accel(cfg, v, v_set)
    if p_target is not None:
        if v_target <= 0.0 and p_target - p < cfg.stop_capture_m and v < cfg.stop_capture_speed_mps:
            return cfg.a_min_mps2
        a = min(a, sliding_mode_accel(cfg, p, v, p_target, v_target))
        a_env = envelope_accel(cfg, p, v, p_target, v_target)
        if a_env is not None:
            a = min(a, a_env)
    return saturate(cfg, a)


def follow_target(cfg: SlidingModeConfig, lead_rear_m: float, own_speed_mps: float) -> float:
    """Target front position behind a leader whose rear bumper is at lead_rear_m."""
    return lead_rear_m - cfg.follow_gap_m - cfg.follow_time_gap_s * own_speed_mps
