r"""TOML configurations of simulations and sweeps, for the command line.

A configuration is a dict of tables whose keys are the parameter names of the Python API:

```toml
[robot]            # SnakeRobot
n_links = 10
half_length = 0.07 # m
mass = 1.0         # kg; inertia (kg m^2) is optional, m l^2 / 3 by default

[friction]         # model = "viscous" | "coulomb" | "directional_coulomb"
model = "viscous"
ct = 1.0
cn = 10.0

[gait]             # type = "lateral_undulation" | "eel_like" | "joint_gait"
type = "lateral_undulation"
amplitude = 0.5235987755982988
angular_frequency = 3.141592653589793
phase_shift = 0.5235987755982988
offset = 0.0       # heading_gain (and heading) wrap the gait in HeadingControl;
# path = [[0.0, 0.5], [10.0, 0.5]]  # m, waypoints [x, y]: with look_ahead (m) and
# look_ahead = 0.5                  # path_gain, they wrap the gait in PathFollowing
# path_gain = 0.5                   # instead (one or the other, not both)

[controller]       # type = "linearising_pd" | "torque_pd"
type = "linearising_pd"
kp = 20.0
kd = 5.0

[environment]      # optional: jaxsnake.Environment; without it the plane is level and open
slope = 0.0        # rad, the tilt of the plane
downhill = 0.0     # rad, the direction of steepest descent in the plane
pegs = [[0.5, 0.11, 0.03], [0.625, -0.11, 0.03]]  # rows [x, y, radius] (m)
walls = [[0.0, -0.5, 1.5707963267948966]]        # rows [x, y, angle of the normal] (m, rad)
link_half_width = 0.03       # m
contact_stiffness = 100000.0 # N/m
contact_damping_ratio = 1.0
# contact_friction = 0.3     # Coulomb coefficient at a contact; frictionless without it

[simulation]
t1 = 20.0
t0 = 0.0
n_save = 401       # evenly spaced save times in [t0, t1]
rtol = 1e-6
atol = 1e-8
max_steps = 65536
solver = "auto"    # or a Diffrax solver's name: "Tsit5", "Dopri5", "Kvaerno5", ...

[sweep]            # sweep configurations only
amplitude = [0.3, 0.5, 0.7]                       # a list of values...
phase_shift = { start = 0.2, stop = 0.8, num = 4 } # ...or an evenly spaced range
window = 4.0                                      # s, averages over [t1 - window, t1]
chunk_size = 128                                  # rollouts integrated together
# environment.slope = [0.0, 0.1]  # a parameter by its table (or plainly: slope = [...])
```

Obstacles (pegs, walls) are resolved by `MoreauTimeStepping`, under `linearising_pd` or
`torque_pd`, on any friction law whose dissipation is convex; other combinations are
refused at load, naming the key to change.

`load_config` merges a file over `default_config()` (a table whose `model` or `type`
differs from the default's is merged over that model's own defaults; an `[environment]`
table over the defaults of `Environment`) and validates it;
`validate` raises `ConfigError` naming the offending key as `section.key`; `build` turns a
configuration into the robot, gait, controller and the keyword arguments of
`jaxsnake.simulate`.

The package: `_tables` (the schema, the defaults, `ConfigError`), `_values` (keys and
values), `_models` (the models a table describes), `_validation` (`validate`,
`CheckedConfig`), `_building` (`build`, the sweep grid), `_reading` (files, `merge`) and
`_writing` (TOML out).
"""

from __future__ import annotations

from ._building import build, sweep_grid, sweep_options
from ._reading import load_config, merge, read_toml, split_table
from ._tables import (
    OPTIONAL_SECTIONS,
    SECTIONS,
    SOLVERS,
    ConfigError,
    default_config,
    example_sweep_config,
)
from ._validation import CheckedConfig, validate
from ._values import check_value, suggest
from ._writing import dump_config, save_config

# Public under this module's name, wherever they are defined.
ConfigError.__module__ = CheckedConfig.__module__ = __name__

__all__ = [
    "CheckedConfig",
    "ConfigError",
    "check_value",
    "read_toml",
    "split_table",
    "suggest",
    "default_config",
    "example_sweep_config",
    "load_config",
    "merge",
    "validate",
    "build",
    "sweep_grid",
    "sweep_options",
    "dump_config",
    "save_config",
    "SECTIONS",
    "OPTIONAL_SECTIONS",
    "SOLVERS",
]
