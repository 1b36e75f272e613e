"""Objectives and constraints against the trajectory they read: composed objectives, and
the peak torque and joint-angle limits over a dense window of save times.
"""

from __future__ import annotations

import numpy as np
import pytest

import jaxsnake as js
from jaxsnake._optimise import (
    AverageSpeed,
    DistancePerEnergy,
    JointAngleLimit,
    TorqueLimit,
    rollout_metrics,
)

N = 4
WINDOW = (2.0, 4.0)
GAIT = dict(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)


def tiny_problem():
    robot = js.SnakeRobot(N, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
    return robot, js.LateralUndulation(**GAIT), js.LinearisingPD(20.0, 5.0)


def test_objectives_and_constraints_against_the_trajectory():
    robot, gait, controller = tiny_problem()
    torque, angle = TorqueLimit(1.0, *WINDOW, num=21), JointAngleLimit(1.0, *WINDOW, num=21)
    objective = AverageSpeed(*WINDOW) - 0.5 * DistancePerEnergy(*WINDOW)
    value, g, tr = rollout_metrics(robot, gait, controller, objective, [torque, angle])
    assert set(np.linspace(*WINDOW, 21)) <= set(np.asarray(tr.ts).tolist())
    d = np.asarray(tr.displacement(*WINDOW))
    speed = np.linalg.norm(d) / (WINDOW[1] - WINDOW[0])
    energy = float(tr.actuator_energy(*WINDOW))
    assert value == pytest.approx(speed - 0.5 * np.linalg.norm(d) / energy, rel=1e-12)
    inside = (np.asarray(tr.ts) >= WINDOW[0]) & (np.asarray(tr.ts) <= WINDOW[1])
    phi, _ = tr.joint_angles()
    assert g[0] == pytest.approx(np.max(np.abs(np.asarray(tr.u)[inside])) - 1.0, rel=1e-12)
    assert g[1] == pytest.approx(np.max(np.abs(np.asarray(phi)[inside])) - 1.0, rel=1e-12)
    # the joint angles track the gait's amplitude closely in steady state
    assert 0.3 < g[1] + 1.0 < 0.5
