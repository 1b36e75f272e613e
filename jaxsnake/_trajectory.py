r"""The result of a rollout: `Trajectory`, the state of (2.35) at the save times, with the
locomotion measures researchers report (average forward velocity, mean power, cost of
transport) as methods, and `summary_metrics`, those figures of one rollout over its steady
window (`steady_window`: the last gait periods).

A `Trajectory` from a batch (`jaxsnake.sweep`) carries a leading batch axis on every
array, and every method then returns one value per rollout.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .control import joint_state
from .dynamics import constraint_forces as _constraint_forces
from .kinematics import forward_velocity as _forward_velocity
from .kinematics import heading as _heading
from .kinematics import link_positions as _link_positions
from .robot import SnakeRobot

__all__ = [
    "Trajectory",
    "PER_ROLLOUT_FIELDS",
    "STANDARD_GRAVITY",
    "steady_window",
    "summary_metrics",
]

STANDARD_GRAVITY = 9.81
# The fields of a `Trajectory` that hold one value (or array) per rollout; `ts` and `robot`
# come from a rollout's inputs.
PER_ROLLOUT_FIELDS = (
    "x",
    "u",
    "work",
    "absolute_work",
    "period",
    "success",
    "num_steps",
    "contact_impulse",
)


def _as_arrays(tree):
    # Python numbers (not flags) as arrays: a compiled measure then serves every window
    # rather than compiling again for each new `t_start`.
    is_number = lambda a: isinstance(a, (int, float)) and not isinstance(a, bool)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a) if is_number(a) else a, tree)


def _batchable(method):
    """Let a per-rollout `Trajectory` method run on a batch by mapping over its leading axis.

    The method is compiled, one program per shape: called on the host, a measure is then
    one XLA compilation rather than one per operation (a dozen, for a window's average),
    and a call of a shape seen before compiles nothing.
    """

    @eqx.filter_jit
    def compiled(self, args, kwargs):
        if self.x.ndim == 3:
            return jax.vmap(lambda trajectory: method(trajectory, *args, **kwargs))(self)
        return method(self, *args, **kwargs)

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        return compiled(self, _as_arrays(args), _as_arrays(kwargs))

    return wrapper


class Trajectory(eqx.Module):
    r"""A rollout: the state of (2.35) and the joint torques at the save times.

    From `jaxsnake.sweep`, every array leads with the batch axis B (and `robot`'s leaves do
    too); every method then returns one value per rollout.

    **Fields:**

    - `ts`: save times, shape `(T,)`.
    - `x`: states $[\theta, \mathbf p, \dot\theta, \dot{\mathbf p}]$, shape `(T, 2N+4)`.
    - `u`: joint torques, shape `(T, N-1)`.
    - `work`: actuator work $\int_{t_0}^{t}\mathbf u^T\dot\phi\,ds$ (J), shape `(T,)`.
    - `absolute_work`: $\int_{t_0}^{t}\sum_i|u_i\dot\phi_i|\,ds$ (J), shape `(T,)`, the energy
      drawn by actuators that cannot regenerate. Its integrand has a kink wherever a
      joint's power changes sign, so this quadrature is left out of the step-size
      control and is less accurate than `work` (the tests hold it to 2e-3 of its value).
    - `period`: the gait period $2\pi/\omega$ (s), NaN for a gait without one.
    - `success`: whether the solver reached `t1` with a finite state.
    - `robot`: the robot simulated.
    - `num_steps`: the solver steps the rollout took (shared by the rollouts that were
      integrated as one system).
    - `contact_impulse`: the impulse $\int_{t_0}^{t}\mathbf f\,ds$ (N s) of each obstacle
      on each link, global `(x, y)`, shape `(T, N, K, 2)`, obstacles in the order of
      `jaxsnake.environment` (pegs, then walls); K = 0 without obstacles.
      `contact_forces` gives the mean forces between save times.
    """

    ts: Float[Array, "*batch T"]
    x: Float[Array, "*batch T 2*n+4"]
    u: Float[Array, "*batch T n-1"]
    work: Float[Array, "*batch T"]
    absolute_work: Float[Array, "*batch T"]
    period: Float[Array, "*batch"]
    success: Bool[Array, "*batch"]
    robot: SnakeRobot
    num_steps: Array
    contact_impulse: Float[Array, "*batch T n K 2"]

    @property
    def n_links(self) -> int:
        return self.robot.n_links

    @property
    def theta(self) -> Array:
        """Link angles, shape `(T, N)`."""
        return self.x[..., : self.n_links]

    @property
    def position(self) -> Array:
        """CM position $\\mathbf p$, shape `(T, 2)`."""
        return self.x[..., self.n_links : self.n_links + 2]

    @property
    def velocity(self) -> Array:
        """CM velocity $\\dot{\\mathbf p}$, shape `(T, 2)`."""
        return self.x[..., -2:]

    @_batchable
    def joint_angles(self) -> tuple[Array, Array]:
        r"""Joint angles and rates $(\phi, \dot\phi)$ (2.1), each of shape `(T, N-1)`."""
        return jax.vmap(lambda x: joint_state(self.robot, x))(self.x)

    @_batchable
    def link_positions(self) -> tuple[Array, Array]:
        """Link CM positions (2.11), `(X, Y)`, each of shape `(T, N)`."""
        return jax.vmap(lambda x: _link_positions(self.robot, x))(self.x)

    @_batchable
    def heading(self) -> Array:
        """Heading $\\bar\\theta$ (2.2), shape `(T,)`."""
        return jax.vmap(lambda x: _heading(self.robot, x))(self.x)

    @_batchable
    def forward_velocity(self) -> Array:
        """Forward velocity $\\bar v_t$ (2.5), shape `(T,)`."""
        return jax.vmap(lambda x: _forward_velocity(self.robot, x))(self.x)

    def contact_forces(self) -> Array:
        """The mean force (N) of each obstacle on each link over each interval between save
        times, global `(x, y)`: shape `(T-1, N, K, 2)`, row k over `(ts[k], ts[k+1])`,
        from the scheme's own contact impulses."""
        dt = jnp.diff(self.ts, axis=-1)[..., None, None, None]
        return jnp.diff(self.contact_impulse, axis=-4) / dt

    @_batchable
    def constraint_forces(self) -> tuple[Array, Array]:
        """Joint constraint forces (2.32), `(h_x, h_y)`, each of shape `(T, N-1)`."""
        return jax.vmap(lambda x, u: _constraint_forces(self.robot, x, u))(self.x, self.u)

    def _at(self, values: Array, t) -> Array:
        # Linear interpolation between save times; exact when t is a save time.
        return jnp.interp(t, self.ts, values)

    def _window(self, t_start, t_end, periods):
        t_end = self.ts[-1] if t_end is None else t_end
        if t_start is None:
            t_start = self.ts[0] if periods is None else t_end - periods * self.period
        return t_start, t_end

    @_batchable
    def displacement(self, t_start=None, t_end=None, *, periods=None) -> Array:
        r"""CM displacement $\mathbf p(t_{end}) - \mathbf p(t_{start})$, shape `(2,)`.

        The window defaults to the whole rollout, or to the last `periods` gait periods.
        Window ends that are not save times are interpolated linearly between save times.
        """
        t_start, t_end = self._window(t_start, t_end, periods)
        p = self.position
        return jnp.stack([self._at(p[:, k], t_end) - self._at(p[:, k], t_start) for k in (0, 1)])

    @_batchable
    def average_speed(self, t_start=None, t_end=None, *, periods=None) -> Array:
        r"""Mean CM speed over a window, $|\mathbf p(t_{end}) - \mathbf p(t_{start})| / (t_{end} - t_{start})$."""
        t_start, t_end = self._window(t_start, t_end, periods)
        return jnp.linalg.norm(self.displacement(t_start, t_end)) / (t_end - t_start)

    @_batchable
    def average_forward_velocity(self, periods=1, t_end=None, *, t_start=None) -> Array:
        r"""Average forward velocity over the last `periods` gait periods before `t_end`
        (default the last save time), or over `[t_start, t_end]` when `t_start` is given.

        The CM displacement over the window projected on its mean heading, divided by the
        window's length: the time average of $\bar v_t$ (2.5) when the heading is steady.
        Save times should include the window's start (or be dense).
        """
        t_start, t_end = self._window(t_start, t_end, periods)
        theta_bar = self.heading()
        mean_heading = 0.5 * (self._at(theta_bar, t_start) + self._at(theta_bar, t_end))
        d = self.displacement(t_start, t_end)
        return (d[0] * jnp.cos(mean_heading) + d[1] * jnp.sin(mean_heading)) / (t_end - t_start)

    @_batchable
    def actuator_energy(self, t_start=None, t_end=None, *, absolute=True) -> Array:
        r"""Actuator energy over a window (J): $\int\sum_i|u_i\dot\phi_i|\,dt$, or the net work
        $\int\mathbf u^T\dot\phi\,dt$ with `absolute=False`."""
        t_start, t_end = self._window(t_start, t_end, None)
        work = self.absolute_work if absolute else self.work
        return self._at(work, t_end) - self._at(work, t_start)

    @_batchable
    def mean_power(self, t_start=None, t_end=None, *, absolute=True) -> Array:
        """Mean actuator power over a window (W), absolute by default (see `actuator_energy`)."""
        t_start, t_end = self._window(t_start, t_end, None)
        return self.actuator_energy(t_start, t_end, absolute=absolute) / (t_end - t_start)

    @_batchable
    def cost_of_transport(self, t_start=None, t_end=None, *, gravity=STANDARD_GRAVITY) -> Array:
        r"""Dimensionless cost of transport $E / (Nmg\,d)$ over a window: absolute actuator
        energy per weight and CM distance travelled."""
        t_start, t_end = self._window(t_start, t_end, None)
        distance = jnp.linalg.norm(self.displacement(t_start, t_end))
        return self.actuator_energy(t_start, t_end) / (self.robot.total_mass * gravity * distance)


def _require_one_rollout(trajectory, name: str) -> None:
    """Refuse a batch of rollouts where `name` takes one."""
    if np.ndim(trajectory.x) != 2:
        raise ValueError(
            f"{name} draws one rollout, got a batch of {np.shape(trajectory.x)[0]}; select one "
            "with jax.tree_util.tree_map(lambda a: a[i] if eqx.is_array(a) else a, trajectory)"
        )


def steady_window(trajectory, periods: float = 2.0):
    """The window over which `summary_metrics` averages: the last `periods` gait periods, or
    the whole rollout when it is shorter or the gait has no period.

    **Returns:** `(t_start, t_end, description)`.
    """
    ts = np.asarray(trajectory.ts)
    t0, t1 = float(ts[0]), float(ts[-1])
    period = float(np.asarray(trajectory.period))
    if math.isfinite(period) and periods * period < t1 - t0:
        start = t1 - periods * period
        return start, t1, f"last {periods:g} gait periods, t = {start:.3g}–{t1:.3g} s"
    return t0, t1, f"whole rollout, t = {t0:.3g}–{t1:.3g} s"


@eqx.filter_jit
def _window_metrics(trajectory, t_start, t_end):
    velocity = trajectory.average_forward_velocity(t_start=t_start, t_end=t_end)
    return {
        "average_forward_velocity": velocity,
        "average_speed": trajectory.average_speed(t_start, t_end),
        "actuator_energy": trajectory.actuator_energy(t_start, t_end),
        "total_energy": trajectory.actuator_energy(),
        "mean_power": trajectory.mean_power(t_start, t_end),
        "cost_of_transport": trajectory.cost_of_transport(t_start, t_end),
    }


def summary_metrics(trajectory, periods: float = 2.0) -> dict:
    """Figures of merit of one rollout over `steady_window(trajectory, periods)`.

    **Returns:** a dict of floats: `t_start`, `t_end` and `window` (a description);
    `average_forward_velocity` and `average_speed` (m/s); `actuator_energy` (J, absolute,
    over the window) and `total_energy` (J, absolute, over the whole rollout); `mean_power`
    (W, absolute) and `cost_of_transport` (dimensionless), over the window.
    """
    _require_one_rollout(trajectory, "summary_metrics")
    t_start, t_end, window = steady_window(trajectory, periods)
    dtype = trajectory.ts.dtype
    values = _window_metrics(trajectory, jnp.asarray(t_start, dtype), jnp.asarray(t_end, dtype))
    return {
        "t_start": t_start,
        "t_end": t_end,
        "window": window,
        **{k: float(v) for k, v in values.items()},
    }
