# %% [markdown]
# # Gait stability: steady gaits as periodic orbits
#
# A steady lateral undulation is a periodic orbit. After one period
# $T = 2\pi/\omega$ the robot's shape and body-frame velocities come back to where they
# were; only its position and heading have moved, by a fixed element of SE(2). On open,
# level ground the model of chapter 2 is invariant under rotations and translations of
# the plane, so the orbit lives in the *reduced* state: the joint angles and rates
# $(\phi, \dot\phi)$, the CM velocity in the heading frame and the turning rate.
#
# `jaxsnake.periodic_orbit` finds the orbit directly. It solves $\mathbf P(\mathbf r) =
# \mathbf r$ for the one-period map $\mathbf P$ of the reduced state, by Newton's method,
# with the exact Jacobian of $\mathbf P$ from forward-mode differentiation through the
# rollout. That Jacobian's eigenvalues are the orbit's **Floquet multipliers**. A small
# deviation from the orbit is multiplied by them once per period, so the orbit is
# exponentially stable when all lie inside the unit circle. Liljebäck, Pettersen,
# Stavdahl and Gravdahl (IEEE TAC 56(6), 2011) estimated them for this model by finite
# differences of simulations; here they are exact.
#
# This notebook:
#
# 1. finds one orbit, draws its multipliers, and checks the shape multipliers against
#    the tracking error's own dynamics;
# 2. maps the steady speed and the largest multiplier over amplitude and phase shift, as
#    one batch (`jaxsnake.periodic_orbits`);
# 3. turns the robot with a joint offset, and reads the turning radius off the orbit;
# 4. steers it along a straight path, and shows where path following **loses its
#    stability** as the heading gain rises.
#
# The robot and controller are those of the benchmark problem G3: N = 10 links,
# $l$ = 0.07 m, $m$ = 1 kg, viscous friction $c_t$ = 1, $c_n$ = 10 N s/m, and the
# linearising controller (2.44) with $k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): a coarser map and fewer gains.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
N_GRID = 4 if QUICK else 16  # grid points per gait parameter of the map
GAINS = [0.2, 1.0] if QUICK else [0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0]  # heading gains

# %%
# %matplotlib inline
import time

import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot

matplotlib.rcParams["figure.dpi"] = 80

robot, gait, controller, *_ = js.benchmark_problem("G3")
omega = float(gait.angular_frequency)
period = 2 * np.pi / omega
print(f"G3's gait: amplitude {float(gait.amplitude)} rad, {omega} rad/s (T = {period:.3f} s), "
      f"phase shift {float(gait.phase_shift)} rad")  # fmt: skip

# %% [markdown]
# ## 1. One orbit and its multipliers
#
# `periodic_orbit` first simulates a few periods from rest (`settle_periods`, 4 by
# default) and then takes Newton steps from there.

# %%
start = time.perf_counter()
orbit = js.periodic_orbit(robot, gait, controller)
print(f"found in {orbit.newton_steps} Newton steps, {time.perf_counter() - start:.1f} s "
      f"(compilation included); residual {float(orbit.residual):.1e}")  # fmt: skip
print(f"steady forward velocity {float(orbit.forward_velocity):.4f} m/s, "
      f"lateral drift {float(orbit.lateral_velocity):.1e} m/s, "
      f"turning rate {float(orbit.turning_rate):.1e} rad/s")  # fmt: skip
print(f"mean power {float(orbit.mean_power):.3f} W, "
      f"cost of transport {float(orbit.cost_of_transport()):.3f}")  # fmt: skip
print(f"spectral radius {float(orbit.spectral_radius):.2e}: a deviation shrinks by that "
      f"factor per period, so a rollout comes within 1e-6 of the orbit in about "
      f"{orbit.settling_periods():.0f} periods")  # fmt: skip

# %%
jsplot.plot_multipliers(orbit)

# %% [markdown]
# Under the linearising controller the joints' tracking error obeys
# $\ddot{\tilde\phi} + k_d\dot{\tilde\phi} + k_p\tilde\phi = 0$ (2.45), whatever the
# ground does. So $2(N-1)$ of the multipliers are known in closed form:
# $e^{\lambda T}$ for the two roots $\lambda$ of $\lambda^2 + k_d\lambda + k_p = 0$, each
# $N-1$ times. The remaining three belong to the body's velocities in the heading frame,
# which the ground's friction damps. The rotation and translation of the plane have been
# removed by the reduction, so no multiplier of modulus 1 stands for them.

# %%
kp, kd = float(controller.kp), float(controller.kd)
roots = np.roots([1.0, kd, kp])
predicted = np.exp(roots * period)
multipliers = np.asarray(orbit.multipliers)
n = robot.n_links
for value in predicted:
    close = np.sum(np.isclose(multipliers, value, rtol=1e-4, atol=1e-12))
    print(f"exp(lambda T) = {value:.4e}: {close} of the multipliers (N - 1 = {n - 1})")
shape = np.any([np.isclose(multipliers, v, rtol=1e-4, atol=1e-12) for v in predicted], axis=0)
body = multipliers[~shape]
print("the other three, the body's:", ", ".join(f"{z:.2e}" for z in body))

# %% [markdown]
# ## 2. A stability map over amplitude and phase shift
#
# `periodic_orbits` finds the orbits of a whole batch of gaits in one compiled program,
# Newton's method inside it, and marks any gait whose orbit it did not find. Here it
# maps the steady forward velocity and the spectral radius (the largest multiplier's
# modulus) over amplitude and phase shift at G3's frequency.

# %%
amplitudes = np.linspace(0.05, 1.0, N_GRID)
shifts = np.linspace(0.1, 1.5, N_GRID)
a, d = (v.ravel() for v in np.meshgrid(amplitudes, shifts, indexing="ij"))
gaits = js.LateralUndulation(a, np.full_like(a, omega), d, np.zeros_like(a))
start = time.perf_counter()
orbits = js.periodic_orbits(robot, gaits, controller)
found = np.asarray(orbits.converged)
print(f"{found.sum()} of {found.size} orbits found in {time.perf_counter() - start:.1f} s "
      "(one batch, compilation included)")  # fmt: skip
speed = np.asarray(orbits.forward_velocity).reshape(N_GRID, N_GRID)
radius = np.asarray(orbits.spectral_radius).reshape(N_GRID, N_GRID)
worst = np.unravel_index(np.nanargmax(radius), radius.shape)
print(
    f"spectral radius from {np.nanmin(radius):.2e} to {np.nanmax(radius):.2e}: a "
    f"deviation shrinks by a factor of at least {1 / np.nanmax(radius):.0f} per period"
)
print(f"the least stable gait of the map: amplitude {amplitudes[worst[0]]:.2f} rad, "
      f"phase shift {shifts[worst[1]]:.2f} rad")  # fmt: skip

# %%
figure = jsplot.new_figure(figsize=(11.0, 4.2))
axes = figure.subplots(1, 2)
extent = (shifts[0], shifts[-1], amplitudes[0], amplitudes[-1])
for ax, values, label in (
    (axes[0], speed, "steady forward velocity (m/s)"),
    (axes[1], np.log10(radius), "log10 spectral radius"),
):
    image = ax.imshow(values, origin="lower", aspect="auto", extent=extent)
    figure.colorbar(image, ax=ax, label=label)
    ax.set(xlabel="phase shift (rad)", ylabel="amplitude (rad)", title=label)
figure

# %% [markdown]
# On this ground no gait of the map comes near losing its stability: the printout above
# gives the factor by which a deviation shrinks each period, at the least stable gait,
# so a rollout settles to 1e-6 within a few periods wherever it starts in the map. The
# same map at 16 × 16 on G3C's exact Coulomb ground, where the largest multiplier is
# much closer to the unit circle, is in `benchmarks/results/stability-map.md`.

# %% [markdown]
# ## 3. A turning gait
#
# A joint offset $\phi_0$ added to every joint reference (2.46) bends the mean shape, and
# the robot turns. Its steady orbit says by how much: the heading turns by
# $\Delta\bar\theta$ per period while the CM moves by $(\Delta x, \Delta y)$ in the
# heading frame, so the CM runs round a circle of radius
# $R = |\Delta\mathbf p| / (2\sin(|\Delta\bar\theta|/2))$.

# %%
print("offset (rad)  turn per period (rad)  turning rate (rad/s)  radius (m)  spectral radius")
for offset in (0.0, 0.05, 0.1, 0.2):
    turning = js.periodic_orbit(
        robot,
        js.LateralUndulation(gait.amplitude, omega, gait.phase_shift, offset),
        controller,
    )
    dx, dy, dtheta = np.asarray(turning.displacement)
    chord = np.hypot(dx, dy)
    radius_m = chord / (2 * np.sin(abs(dtheta) / 2)) if abs(dtheta) > 1e-9 else np.inf
    print(f"{offset:12.2f}  {dtheta:21.2e}  {float(turning.turning_rate):20.2e}  "
          f"{radius_m:10.3f}  {float(turning.spectral_radius):15.2e}")  # fmt: skip

# %% [markdown]
# With no offset the gait is mirrored by a half-period shift, so it does not turn: its
# $\Delta\bar\theta$ is zero to the solver's tolerance. A larger offset turns it on a
# tighter circle.

# %% [markdown]
# ## 4. Path following, and where it loses stability
#
# Line-of-sight guidance (`jaxsnake.PathFollowing`) steers the robot onto a straight path
# by adding to the joints the offset $\phi_0 = k_\theta(\bar\theta - \theta_{ref})$,
# where $\theta_{ref}$ points at the path a look-ahead distance $\Delta$ ahead. On a
# straight path the problem keeps its symmetry along the path only, so the orbit's
# reduced state now holds the heading and the cross-track offset too, and its
# multipliers say whether path following converges, and how fast.
#
# The heading gain $k_\theta$ trades speed of convergence for stability. Below, for two
# look-ahead distances, the spectral radius of the path-following orbit as $k_\theta$
# rises: where it crosses 1 the orbit still exists (Newton finds it), but the robot no
# longer settles onto it.

# %%
lateral = js.LateralUndulation(0.5, 2.0, 0.5)
path = jnp.asarray([[-1.0, 0.0], [1000.0, 0.0]])
steering = {}
for look_ahead in (0.5, 1.0):
    for gain in GAINS:
        steered = js.PathFollowing(lateral, path, look_ahead=look_ahead, gain=gain, max_offset=0.3)
        try:
            steering[(look_ahead, gain)] = js.periodic_orbit(robot, steered, controller)
        except RuntimeError as error:  # no orbit found from the settled start
            print(f"look-ahead {look_ahead} m, gain {gain}: {str(error)[:100]}...")
for (look_ahead, gain), found_orbit in steering.items():
    print(f"look-ahead {look_ahead} m, gain {gain:4.2f}: spectral radius "
          f"{float(found_orbit.spectral_radius):.3f}, speed "
          f"{float(found_orbit.forward_velocity):.4f} m/s")  # fmt: skip

# %%
figure = jsplot.new_figure(figsize=(6.0, 4.0))
ax = figure.subplots()
for look_ahead in (0.5, 1.0):
    points = [(g, float(o.spectral_radius)) for (la, g), o in steering.items() if la == look_ahead]
    ax.plot(*zip(*points, strict=True), "o-", label=f"look-ahead {look_ahead} m")
ax.axhline(1.0, color="k", lw=0.8, ls="--")
ax.set(xlabel="heading gain $k_\\theta$", ylabel="spectral radius",
       title="Path following: stability of the steady orbit")  # fmt: skip
ax.legend()
figure

# %% [markdown]
# In the run stored with this notebook, the spectral radius first falls as the gain
# rises from 0.05 (the offset is corrected faster), is least near a gain of 0.35–0.5,
# and rises again as the steering starts to overshoot. With the shorter look-ahead it
# crosses 1 between the gains 0.7 and 1.0: there the guidance is too aggressive, and the
# steady orbit along the path is unstable.
#
# The least stable case: its multipliers, and what a rollout started on its orbit
# does. A deviation of 1e-6 in the cross-track offset grows by about the spectral radius
# per period, until the robot leaves the orbit.

# %%
(look_ahead, gain), unstable = max(
    steering.items(), key=lambda item: float(item[1].spectral_radius)
)
print(f"look-ahead {look_ahead} m, heading gain {gain}")
jsplot.plot_multipliers(unstable)

# %%
steered = js.PathFollowing(lateral, path, look_ahead=look_ahead, gain=gain, max_offset=0.3)
x0 = unstable.state.at[n + 1].add(1e-6)  # the CM 1 µm off the orbit, across the path
periods = 12
ts = float(unstable.period) * jnp.arange(periods + 1)
rollout = js.simulate(robot, steered, controller, ts[-1], x0=x0, ts=ts, rtol=1e-10, atol=1e-12)


def reduced(x):
    """The path-following orbit's reduced state: all but the position along the path."""
    return np.concatenate([x[..., :n], x[..., n + 1 : n + 2], x[..., n + 2 :]], axis=-1)


distance = np.linalg.norm(
    reduced(np.asarray(rollout.x)) - reduced(np.asarray(unstable.state)), axis=-1
)
print("period  distance from the orbit in the reduced state")
for k in range(0, periods + 1, 2):
    print(f"{k:6d}  {distance[k]:.2e}")
print(f"mean growth per period from period 2 on: {(distance[-1] / distance[2]) ** (1 / (periods - 2)):.3f} "
      f"(spectral radius {float(unstable.spectral_radius):.3f})")  # fmt: skip
