r"""jaxsnake: a differentiable simulator of planar snake robots in JAX.

The complex model of Liljebäck, Pettersen, Stavdahl and Gravdahl, *Snake Robots:
Modelling, Mechatronics, and Control* (Springer 2013), chapter 2, as pure functions that
`jax.jit`, `jax.vmap` and `jax.grad` transform.

| name | book |
| --- | --- |
| `SnakeRobot` | Sect. 2.3, Table 2.1 |
| `ViscousFriction` | (2.20)–(2.25) |
| `CoulombFriction` | (2.17)–(2.19) |
| `MoreauTimeStepping` | (2.17)–(2.19) under (2.44)–(2.45), exact stick and slip |
| `ClosedLoopTerm` | the closed loop (2.35) as a Diffrax term, with the engine's state |
| `Environment` | slopes, pegs and walls beyond the chapter's level plane |
| `periodic_orbit` | a steady gait as the fixed point of the one-period map, with its Floquet multipliers |
| `periodic_orbits` | the orbits of a batch of gaits in one compiled program (stability maps) |
| `steady_grid_sweep` | a grid of gait parameters read on each gait's orbit, as a Dataset |
| `link_positions`, `link_velocities` | (2.11), (2.12)–(2.14) |
| `heading`, `forward_velocity` | (2.2), (2.5) |
| `friction_forces` | (2.16) |
| `dynamics`, `constraint_forces` | (2.33)–(2.35), (2.32) |
| `to_joint_coordinates`, `joint_space_model` | (2.36)–(2.41) |
| `linearising_torque`, `control_affine` | (2.44), (2.45)–(2.48) |
"""

from . import checks as checks
from ._closed_loop_term import ClosedLoopTerm as ClosedLoopTerm
from ._closed_loop_term import EngineState as EngineState
from ._fit import FitResult as FitResult
from ._fit import fit_friction as fit_friction
from ._grid_sweep import grid_sweep as grid_sweep
from ._grid_sweep import steady_grid_sweep as steady_grid_sweep
from ._optimise import AbstractConstraint as AbstractConstraint
from ._optimise import AbstractObjective as AbstractObjective
from ._optimise import AugmentedLagrangian as AugmentedLagrangian
from ._optimise import AverageForwardVelocity as AverageForwardVelocity
from ._optimise import AverageSpeed as AverageSpeed
from ._optimise import Constraint as Constraint
from ._optimise import DistancePerEnergy as DistancePerEnergy
from ._optimise import JointAngleLimit as JointAngleLimit
from ._optimise import MeanPowerLimit as MeanPowerLimit
from ._optimise import Objective as Objective
from ._optimise import OptimisationResult as OptimisationResult
from ._optimise import SteadyCostOfTransport as SteadyCostOfTransport
from ._optimise import SteadyPowerLimit as SteadyPowerLimit
from ._optimise import SteadyVelocity as SteadyVelocity
from ._optimise import TorqueLimit as TorqueLimit
from ._optimise import benchmark_problem as benchmark_problem
from ._optimise import optimise_gait as optimise_gait
from ._orbit_batch import periodic_orbits as periodic_orbits
from ._periodic import PeriodicOrbit as PeriodicOrbit
from ._periodic import periodic_orbit as periodic_orbit
from ._schema import Parameter as Parameter
from ._simulate import simulate as simulate
from ._solve_options import SolveOptions as SolveOptions
from ._solve_options import SolveShortcuts as SolveShortcuts
from ._solver_rules import SolverRefusal as SolverRefusal
from ._solver_rules import default_solver as default_solver
from ._solvers.base import EngineLayout as EngineLayout
from ._solvers.closed_loop_rosenbrock import ClosedLoopRosenbrock as ClosedLoopRosenbrock
from ._solvers.moreau_time_stepping import MoreauTimeStepping as MoreauTimeStepping
from ._sweep import sweep as sweep
from ._trajectory import Trajectory as Trajectory
from ._trajectory import steady_window as steady_window
from ._trajectory import summary_metrics as summary_metrics
from ._version import __version__ as __version__
from .control import AbstractController as AbstractController
from .control import AbstractLinearisingController as AbstractLinearisingController
from .control import AbstractTorqueController as AbstractTorqueController
from .control import LinearisingPD as LinearisingPD
from .control import TorquePD as TorquePD
from .dynamics import constraint_forces as constraint_forces
from .dynamics import dynamics as dynamics
from .environment import Environment as Environment
from .friction import AbstractFriction as AbstractFriction
from .friction import CoulombFriction as CoulombFriction
from .friction import DirectionalCoulombFriction as DirectionalCoulombFriction
from .friction import ViscousFriction as ViscousFriction
from .gaits import AbstractGait as AbstractGait
from .gaits import CallableGait as CallableGait
from .gaits import EelLike as EelLike
from .gaits import JointGait as JointGait
from .gaits import LateralUndulation as LateralUndulation
from .guidance import HeadingControl as HeadingControl
from .guidance import PathFollowing as PathFollowing
from .joint_space import control_affine as control_affine
from .joint_space import from_joint_coordinates as from_joint_coordinates
from .joint_space import joint_space_model as joint_space_model
from .joint_space import linearised_dynamics as linearised_dynamics
from .joint_space import linearising_torque as linearising_torque
from .joint_space import to_joint_coordinates as to_joint_coordinates
from .kinematics import forward_velocity as forward_velocity
from .kinematics import friction_forces as friction_forces
from .kinematics import heading as heading
from .kinematics import link_positions as link_positions
from .kinematics import link_velocities as link_velocities
from .robot import SnakeRobot as SnakeRobot
