"""Pinocchio model of the paper's manipulator: kinematics, dynamics, path tables."""

import numpy as np
import pytest

from millenv import params
from millenv.sim.robot import Robot, path_tables, shipped_urdf_path, urdf_text

P = params.preset("paper")
G = 9.81


@pytest.fixture(scope="module")
def robot():
    return Robot(P)


def test_shipped_urdf_is_generated_from_params():
    with open(shipped_urdf_path()) as f:
        assert f.read() == urdf_text(P.robot)


def test_ik_fk_round_trip_and_elbow_angle(robot):
    mid = P.cell.reach_mid_m
    for x in (mid + 0.1, mid, mid - 0.1):
        q = robot.ik(robot.tool_position(x))
        np.testing.assert_allclose(robot.fk(q), robot.tool_position(x), atol=1e-12)
        assert abs(q[1] + q[2] + q[3]) < 1e-12          # spindle stays vertical
    q_mid = robot.ik(robot.tool_position(mid))
    assert np.rad2deg(q_mid[2]) == pytest.approx(45.0, abs=1e-9)


def test_mass_matrix_symmetric_positive_definite_along_path(robot):
    t = path_tables(robot, 0.2, 5e-3)
    for M in t.mass:
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0


def test_jacobian_matches_finite_differences(robot):
    q = robot.ik(robot.tool_position(P.cell.reach_mid_m)) + np.array([0.05, -0.03, 0.02, 0.04])
    J = robot.jacobian(q)
    h = 1e-7
    for i in range(4):
        dq = np.zeros(4)
        dq[i] = h
        col = (robot.fk(q + dq) - robot.fk(q - dq)) / (2 * h)
        np.testing.assert_allclose(J[:, i], col, atol=1e-7)


def test_normal_deviation_set_by_column_joint(robot):
    x = P.cell.reach_mid_m
    J = robot.jacobian(robot.ik(robot.tool_position(x)))
    assert J[1, 0] == pytest.approx(x, rel=1e-12)        # dY/dq1 = reach
    np.testing.assert_allclose(J[1, 1:], 0.0, atol=1e-12)


def test_gravity_matches_hand_computation_at_zero_pose(robot):
    rp = P.robot
    l1, l2 = rp.shoulder_length_m, rp.elbow_length_m
    g = robot.gravity(np.zeros(4))
    # zero pose: links horizontal along +X; wrist COM hangs below the wrist axis
    shoulder = -G * (rp.shoulder_mass_kg * l1 / 2 + rp.elbow_mass_kg * (l1 + l2 / 2) + rp.wrist_mass_kg * (l1 + l2))
    elbow = -G * (rp.elbow_mass_kg * l2 / 2 + rp.wrist_mass_kg * l2)
    np.testing.assert_allclose(g, [0.0, shoulder, elbow, 0.0], rtol=1e-3, atol=1e-9)
    # Pinocchio's g has standard gravity 9.81
    assert np.linalg.norm(robot.model.gravity.linear) == pytest.approx(9.81)


def test_unreachable_cell_raises():
    with pytest.raises(ValueError, match="reach_mid_m"):
        Robot(params.replace(P, {"cell.reach_mid_m": 3.0}))
