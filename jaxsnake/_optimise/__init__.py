"""Gait optimisation through the rollout, one concept a module.

- `objectives`: the scalars to maximise (`AverageSpeed`, ...), and their sums and scalings.
- `constraints`: the inequalities $g \\le 0$ (`MeanPowerLimit`, `TorqueLimit`, ...).
- `augmented_lagrangian`: the constraint handling, its multiplier and penalty updates.
- `bounds`: the bounds on the gait's leaves, kept by reparameterisation.
- `rollout`: the batched rollout the optimisers differentiate, on the shared engine.
- `gait`: `optimise_gait` and what it returns.
- `problems`: the benchmark problems and the metrics of one rollout.
- `steady`: the steady terms, read on the periodic orbit, and their rollout.

Friction identification, which differentiates the same rollout, is `jaxsnake._fit`.
"""

from .augmented_lagrangian import AugmentedLagrangian as AugmentedLagrangian
from .bounds import gait_leaf_names as gait_leaf_names
from .constraints import AbstractConstraint as AbstractConstraint
from .constraints import Constraint as Constraint
from .constraints import JointAngleLimit as JointAngleLimit
from .constraints import MeanPowerLimit as MeanPowerLimit
from .constraints import TorqueLimit as TorqueLimit
from .gait import OptimisationHistory as OptimisationHistory
from .gait import OptimisationResult as OptimisationResult
from .gait import optimise_gait as optimise_gait
from .objectives import AbstractObjective as AbstractObjective
from .objectives import AverageForwardVelocity as AverageForwardVelocity
from .objectives import AverageSpeed as AverageSpeed
from .objectives import DistancePerEnergy as DistancePerEnergy
from .objectives import Objective as Objective
from .problems import BENCHMARK_PROBLEMS as BENCHMARK_PROBLEMS
from .problems import benchmark_problem as benchmark_problem
from .problems import rollout_metrics as rollout_metrics
from .steady import SteadyCostOfTransport as SteadyCostOfTransport
from .steady import SteadyPowerLimit as SteadyPowerLimit
from .steady import SteadyVelocity as SteadyVelocity
