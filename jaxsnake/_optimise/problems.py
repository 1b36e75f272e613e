r"""The two benchmark gait-optimisation problems, and the metrics of one rollout for
reports and checks.
"""

from __future__ import annotations

import numpy as np

from ..control import LinearisingPD
from ..friction import ViscousFriction
from ..gaits import JointGait, LateralUndulation
from ..robot import SnakeRobot
from .constraints import MeanPowerLimit
from .objectives import AverageSpeed
from .rollout import check_terms, save_times

__all__ = ["BENCHMARK_PROBLEMS", "benchmark_problem", "rollout_metrics"]

BENCHMARK_PROBLEMS = ("G3", "G19")


def benchmark_problem(name: str = "G3"):
    r"""One of the two benchmark gait-optimisation problems, shared by the command line, the
    benchmark and the notebooks.

    Both: a robot of N = 10 links, half-length 0.07 m, mass 1 kg, viscous friction
    $c_t = 1$, $c_n = 10$ N s/m, tracked by `LinearisingPD(kp=20, kd=5)` from rest, straight.
    Maximise the average speed $v = |\mathbf p(20) - \mathbf p(10)| / 10$ subject to a mean
    absolute actuator power over [10, 20] s of at most 1 W.

    - `"G3"`: `LateralUndulation` with amplitude in [0, 1.2] rad, angular frequency in
      [0.5, 4] rad/s, phase shift in [0.1, 1.5] rad and offset fixed at 0 (3 parameters).
    - `"G19"`: `JointGait` with a per-joint amplitude in [0, 1.2] rad and a free phase per
      joint (9 + 9), one angular frequency in [0.5, 4] rad/s, offsets fixed at 0 (19
      parameters).

    **Returns:** `(robot, gait0, controller, objective, constraints, bounds)`, ready for
    `optimise_gait(robot, gait0, controller, objective, constraints=constraints,
    bounds=bounds, steps=...)`.
    """
    if name not in BENCHMARK_PROBLEMS:
        raise ValueError(f"problem must be one of {BENCHMARK_PROBLEMS}, got {name!r}")
    robot = SnakeRobot(10, 0.07, 1.0, ViscousFriction(1.0, 10.0))
    controller = LinearisingPD(20.0, 5.0)
    objective = AverageSpeed(10.0, 20.0)
    constraints = (MeanPowerLimit(1.0, 10.0, 20.0),)
    lateral = LateralUndulation(0.5, 1.5, 0.6, 0.0)
    if name == "G3":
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
