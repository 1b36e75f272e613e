r"""The benchmark gait-optimisation problems, and the metrics of one rollout for
reports and checks.
"""

from __future__ import annotations

import numpy as np

from ..control import LinearisingPD, TorquePD
from ..friction import CoulombFriction, ViscousFriction
from ..gaits import JointGait, LateralUndulation
from ..robot import SnakeRobot
from .constraints import MeanPowerLimit
from .objectives import AverageSpeed
from .rollout import check_terms, save_times

__all__ = ["BENCHMARK_PROBLEMS", "benchmark_problem", "rollout_metrics"]

BENCHMARK_PROBLEMS = ("G3", "G19", "G3C", "G19C", "G3R")


def benchmark_problem(name: str = "G3"):
    r"""One of the benchmark gait-optimisation problems, shared by the command line, the
    benchmark and the notebooks.

    All: a robot of N = 10 links, half-length 0.07 m, mass 1 kg, tracked by
    `LinearisingPD(kp=20, kd=5)` from rest, straight. Maximise the average speed
    $v = |\mathbf p(20) - \mathbf p(10)| / 10$ subject to a limit on the mean actuator
    power over [10, 20] s.

    - `"G3"`: viscous friction $c_t = 1$, $c_n = 10$ N s/m, power at most 1 W;
      `LateralUndulation` with amplitude in [0, 1.2] rad, angular frequency in
      [0.5, 4] rad/s, phase shift in [0.1, 1.5] rad and offset fixed at 0 (3 parameters).
    - `"G19"`: as G3, with a `JointGait`: a per-joint amplitude in [0, 1.2] rad and a free
      phase per joint (9 + 9), one angular frequency in [0.5, 4] rad/s, offsets fixed at 0
      (19 parameters).
    - `"G3C"`, `"G19C"`: G3 and G19 on the book's exact Coulomb ground,
      `CoulombFriction(mu_t=0.1, mu_n=1.0)` of (2.17)–(2.19) (integrated by
      `MoreauTimeStepping`), with the power limit at 5 W on the mean *net* actuator
      power (`MeanPowerLimit(..., absolute=False)`), the power the ground dissipates: on
      exact Coulomb ground the absolute power is not resolved at a usable step (see
      `MeanPowerLimit`). Sliding alone dissipates several watts there.
    - `"G3R"`: G3C on a robot of servo-like joints, `TorquePD(kp=50, kd=5, max_torque=3)`
      in place of the linearising controller: the joints follow the gait only as far as
      3 N m of torque lets them, and the friction and the body's inertia bend them (the
      step over all N + 2 velocities of `MoreauTimeStepping`).

    **Returns:** `(robot, gait0, controller, objective, constraints, bounds)`, ready for
    `optimise_gait(robot, gait0, controller, objective, constraints=constraints,
    bounds=bounds, steps=...)`.
    """
    if name not in BENCHMARK_PROBLEMS:
        raise ValueError(f"problem must be one of {BENCHMARK_PROBLEMS}, got {name!r}")
    coulomb = name not in ("G3", "G19")
    friction = CoulombFriction(0.1, 1.0) if coulomb else ViscousFriction(1.0, 10.0)
    robot = SnakeRobot(10, 0.07, 1.0, friction)
    controller = LinearisingPD(20.0, 5.0)
    if name == "G3R":
        controller = TorquePD(50.0, 5.0, max_torque=3.0)
    objective = AverageSpeed(10.0, 20.0)
    if coulomb:
        constraints = (MeanPowerLimit(5.0, 10.0, 20.0, absolute=False),)
    else:
        constraints = (MeanPowerLimit(1.0, 10.0, 20.0),)
    lateral = LateralUndulation(0.5, 1.5, 0.6, 0.0)
    if name in ("G3", "G3C", "G3R"):
        bounds = {
            "amplitude": (0.0, 1.2),
            "angular_frequency": (0.5, 4.0),
            "phase_shift": (0.1, 1.5),
            "offset": None,
        }
        return robot, lateral, controller, objective, constraints, bounds
    gait = JointGait.from_lateral_undulation(lateral, robot.n_links - 1)
    bounds = {"amplitudes": (0.0, 1.2), "angular_frequency": (0.5, 4.0), "offsets": None}
    return robot, gait, controller, objective, constraints, bounds


def rollout_metrics(robot, gait, controller, objective, constraints, **simulate_kwargs):
    """The objective and each constraint's $g$ for one gait, by `jaxsnake.simulate` at the
    terms' save times (for reports and checks).

    **Returns:** `(objective, constraints (C,), trajectory)`.
    """
    from .._simulate import simulate

    objective, constraints = check_terms(objective, constraints)
    grid, t_end = save_times((objective, *constraints), None, None)
    trajectory = simulate(robot, gait, controller, t_end, ts=grid, **simulate_kwargs)
    g = np.asarray([float(c(trajectory)) for c in constraints])
    return float(objective(trajectory)), g, trajectory
