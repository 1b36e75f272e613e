r"""Pictures and animations of rollouts and sweeps, with Matplotlib.

Every function draws on a Matplotlib `Axes` it is given, or makes its own
`matplotlib.figure.Figure` (rendered by the Agg backend, without `pyplot`, so that nothing
here changes the backend of an interactive session) and returns it. `save_figure` and
`animate` write files atomically: to a temporary file in the destination's directory, then
`os.replace`.

Angles are shown in degrees, times in s, lengths in m, torques in N m and powers in W.

| name | draws |
| --- | --- |
| `new_figure`, `save_figure` | a figure without `pyplot`; saving it atomically |
| `draw_snake` | the robot in one state, with its heading (2.2) and friction forces (2.16), in its environment with the contact forces |
| `draw_environment` | pegs, walls and a slope's downhill direction (`jaxsnake.Environment`) |
| `plot_path` | the CM path with the robot at a few instants |
| `plot_joint_tracking` | joint angles against the gait's references |
| `plot_torques_and_power` | joint torques and actuator power |
| `summary_figure` | one page of the three, titled with `jaxsnake.summary_metrics` |
| `plot_contact_forces` | the contact force of each obstacle, or on each link, over time |
| `animate` | a GIF or MP4 of a rollout |
| `plot_sweep_heatmap`, `plot_sweep_line` | a `jaxsnake.grid_sweep` dataset |
| `plot_history` | the iterates of `jaxsnake.optimise_gait` |
| `plot_multipliers` | a `jaxsnake.PeriodicOrbit`'s Floquet multipliers with the unit circle |
| `plot_fit` | observed positions against a `jaxsnake.fit_friction` result |
| `plot_stick_slip` | which links stick, along or across, over time (exact Coulomb, (2.17)) |
| `stick_masks`, `stick_fractions` | the stick states as arrays; each link's fraction stuck |

Where the robot is drawn (`draw_snake`, `plot_path`, `animate`), a robot with an
environment is drawn in it; among obstacles its links are drawn as their contact
capsules and the obstacles' forces on them as arrows at the contact points.

`VARIABLES` and `PARAMETERS` hold the long names and units the sweep pictures label with.
"""

from ._animation import animate as animate
from ._common import PARAMETERS as PARAMETERS
from ._common import VARIABLES as VARIABLES
from ._common import new_figure as new_figure
from ._common import save_figure as save_figure
from ._contacts import plot_contact_forces as plot_contact_forces
from ._environment import draw_environment as draw_environment
from ._optimisation import plot_fit as plot_fit
from ._optimisation import plot_history as plot_history
from ._orbit import plot_multipliers as plot_multipliers
from ._rollout import plot_joint_tracking as plot_joint_tracking
from ._rollout import plot_path as plot_path
from ._rollout import plot_torques_and_power as plot_torques_and_power
from ._rollout import summary_figure as summary_figure
from ._snake import draw_snake as draw_snake
from ._stick_slip import plot_stick_slip as plot_stick_slip
from ._stick_slip import stick_fractions as stick_fractions
from ._stick_slip import stick_masks as stick_masks
from ._sweep import plot_sweep_heatmap as plot_sweep_heatmap
from ._sweep import plot_sweep_line as plot_sweep_line

__all__ = [
    "new_figure",
    "save_figure",
    "draw_snake",
    "draw_environment",
    "plot_path",
    "plot_joint_tracking",
    "plot_torques_and_power",
    "animate",
    "plot_sweep_heatmap",
    "plot_sweep_line",
    "summary_figure",
    "plot_contact_forces",
    "plot_stick_slip",
    "stick_masks",
    "stick_fractions",
]
