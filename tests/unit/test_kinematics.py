"""The ego's triple integrator against its analytic solution (the MPC and the ego mirror share it,
and the test references write the dynamics out on their own, so this pins the product's copy)."""

import numpy as np
import pytest
from scipy.linalg import expm

from rlmpc_sumo.vehicle.kinematics import EgoModel, EgoState, triple_integrator


@pytest.mark.parametrize("dt", [0.033, 0.1, 0.25, 1.0])
def test_triple_integrator_is_the_exact_zero_order_hold(dt):
    A, B = triple_integrator(dt)
    assert A.shape == (3, 3) and B.shape == (3,)  # x = [p, v, a], u = jerk
    A_ref = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B_ref = np.array([dt**3 / 6, dt**2 / 2, dt])
    np.testing.assert_allclose(A, A_ref, rtol=1e-15, atol=0)
    np.testing.assert_allclose(B, B_ref, rtol=1e-15, atol=0)
    # the same from the continuous model: expm of [[F, G], [0, 0]] dt holds A and B
    M = np.zeros((4, 4))
    M[0, 1] = M[1, 2] = M[2, 3] = 1.0  # p' = v, v' = a, a' = u
    E = expm(M * dt)
    np.testing.assert_allclose(A, E[:3, :3], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(B, E[:3, 3], rtol=1e-14, atol=1e-15)


def test_ego_model_follows_the_closed_form_under_constant_jerk():
    dt, (p0, v0, a0), j = 0.1, (3.0, 12.0, -1.5), 0.8
    ego = EgoModel(dt, EgoState(p0, v0, a0))
    for k in range(1, 51):
        s = ego.step(j)
        t = k * dt
        want = (p0 + v0 * t + a0 * t**2 / 2 + j * t**3 / 6, v0 + a0 * t + j * t**2 / 2, a0 + j * t)
        np.testing.assert_allclose([s.position_m, s.speed_mps, s.accel_mps2], want, rtol=1e-12)


def test_ego_model_stops_instead_of_reversing():
    ego = EgoModel(0.1, EgoState(5.0, 0.2, -6.0))  # would reach v < 0 within the step
    s = ego.step(0.0)
    assert (s.position_m, s.speed_mps, s.accel_mps2) == (5.0, 0.0, 0.0)
