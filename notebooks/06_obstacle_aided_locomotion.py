# %% [markdown]
# # Obstacle-aided locomotion: a snake robot that moves only by pushing on pegs
#
# Chapter 2 puts the robot on an open plane, where it moves because the ground resists
# sliding sideways more than along ($c_n > c_t$, or $\mu_n > \mu_t$). Take that
# anisotropy away and the robot cannot move at all; put pegs around it and it can, by
# pushing on them. This notebook shows it with `jaxsnake.Environment`, whose pegs and
# walls `jaxsnake.MoreauTimeStepping` resolves as stiff, damped contacts inside its
# implicit step (see `jaxsnake.environment`):
#
# 1. on isotropic viscous ground the CM cannot leave rest on open ground, and among pegs
#    it moves forward;
# 2. the robot among the pegs, with the pegs' contact forces;
# 3. how deep the capsules penetrate, against the stated $\lambda/\kappa$;
# 4. a short gradient-based optimisation of the gait for the peg field
#    (`jaxsnake.optimise_gait`, gradients through the contacts);
# 5. forward speed against the pegs' row offset, for the first and the optimised gait,
#    each a single batched `jaxsnake.simulate` over peg layouts;
# 6. on a slope, with ground friction that differs forward and backward.
#
# The robot is the book's: N = 10 links, $l$ = 0.07 m, $m$ = 1 kg, its joints driven by
# the linearising controller (2.44) with $k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹, on isotropic
# viscous ground $c_t = c_n$ = 3 N s/m (2.22). The pegs stand in two staggered rows, 0.25
# m apart along each row, at $y = \pm d$ ($d$ = 0.11 m unless swept), of radius 0.03 m;
# the links are capsules of half-width 0.03 m, the contacts springs of stiffness
# $\kappa = 10^5$ N/m, critically damped for one link.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): one gait period, fewer layouts and gradient steps.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
OFFSETS = (
    [0.11, 0.30] if QUICK else [0.09, 0.11, 0.13, 0.15, 0.17, 0.20, 0.24, 0.30]
)  # m, the rows' offsets swept
STEPS = 2 if QUICK else 5  # gradient steps of the optimisation

# %%
# %matplotlib inline
import math

import equinox as eqx
import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot
from jaxsnake.kinematics import contact_gaps

matplotlib.rcParams["figure.dpi"] = 80

N, HALF_LENGTH, MASS, C = 10, 0.07, 1.0, 3.0
RADIUS, SPACING = 0.03, 0.25
T1 = 2.0 if QUICK else 4.0  # s; the gait period 2 pi / omega is 3.1 s
ts = jnp.linspace(0.0, T1, 81)
controller = js.LinearisingPD(kp=20.0, kd=5.0)
friction = js.ViscousFriction(C, C)  # c_t = c_n: isotropic


def peg_field(offset):
    """Two staggered rows, (x, y, radius): x = -1.0, -0.75, ..., 1.75 at y = +offset and the
    same x + 0.125 at y = -offset."""
    xs = np.arange(-1.0, 1.75 + 1e-9, SPACING)
    top = np.column_stack([xs, np.full_like(xs, offset), np.full_like(xs, RADIUS)])
    bottom = np.column_stack(
        [xs + SPACING / 2, np.full_like(xs, -offset), np.full_like(xs, RADIUS)]
    )
    return np.concatenate([top, bottom])


def gait(amplitude, phase_shift):
    # Every leaf a float64 array (none weakly typed), so that every gait here shares one
    # compiled rollout, and the optimiser's steps one compiled gradient.
    as_array = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    return js.LateralUndulation(
        as_array(amplitude), as_array(2.0), as_array(phase_shift), offset=as_array(0.0)
    )


def one(batch, b):
    """Rollout b of a batch (every leaf of a batched rollout leads with the batch axis)."""
    return jax.tree_util.tree_map(lambda a: a[b] if eqx.is_array(a) else a, batch)


# Straight, at rest, heading towards -x with its CM at x = 1 m: the head is among the
# pegs and 1.3 m of the field lie ahead of it.
x0 = jnp.zeros(2 * N + 4).at[:N].set(math.pi).at[N].set(1.0)
gait0 = gait(0.5, 0.6)  # alpha = 0.5 rad, omega = 2 rad/s, delta = 0.6 rad

# %% [markdown]
# ## On open ground the CM cannot move
#
# With $c_t = c_n = c$ the friction force on link $i$ is $-c\,\dot{\mathbf p}_i$ in any
# frame, so the sum of the friction forces is $-c\sum_i \dot{\mathbf p}_i = -cN\dot{\mathbf
# p}$ (2.4), and (2.29) reads
# $$\ddot{\mathbf p} = -\frac{c}{m}\,\dot{\mathbf p}:$$
# started at rest, the CM stays where it is whatever the joints do. Among pegs the sum of
# the external forces includes the contact forces, and nothing forbids forward motion.
#
# All the rollouts of this notebook are one batch: each layout of pegs, `pegs` of shape
# `(B, K, 3)`, is one rollout of a single `jaxsnake.simulate` call. Open ground is the
# first of them, a layout whose pegs stand 10 m away and are never touched.

# %%
layouts = np.stack([peg_field(10.0)] + [peg_field(d) for d in OFFSETS])
robots = js.SnakeRobot(N, HALF_LENGTH, MASS, friction, environment=js.Environment(pegs=layouts))
batch0 = js.simulate(robots, gait0, controller, T1, x0=x0, ts=ts)
assert bool(jnp.all(batch0.success))


def speed_along_field(batch):
    """The mean speed towards -x over the rollout (m/s), one per layout."""
    return np.asarray(batch.position[:, 0, 0] - batch.position[:, -1, 0]) / T1


def lateral_drift(batch):
    return np.asarray(jnp.max(jnp.abs(batch.position[..., 1] - batch.position[:, :1, 1]), axis=1))


open_ground = one(batch0, 0)
k_ref = OFFSETS.index(0.11) + 1
print(
    "open ground: largest CM displacement "
    f"{float(jnp.max(jnp.abs(open_ground.position - open_ground.position[0]))):.1e} m, "
    f"largest CM speed {float(jnp.max(jnp.abs(open_ground.velocity))):.1e} m/s"
)
print(
    f"among pegs (d = 0.11 m): {speed_along_field(batch0)[k_ref]:.3f} m/s towards -x, "
    f"CM drifting up to {lateral_drift(batch0)[k_ref]:.2f} m sideways"
)

# %% [markdown]
# ## The robot among the pegs
#
# Snapshots of the rollout with $d$ = 0.11 m: the pegs as grey discs, the links as their
# capsules, and the force of each peg on each link as a purple arrow at the contact point
# (the mean force over the save interval before the snapshot). Below, the total force of
# each peg on the robot over time.

# %%
reference = one(batch0, k_ref)
fig = jsplot.plot_path(reference, n_snapshots=5)
fig

# %%
fig = jsplot.plot_contact_forces(reference)
fig.axes[0].set_yscale("symlog", linthresh=1.0)
fig

# %% [markdown]
# The first gait's body wave, some 0.3 m from side to side, does not fit between rows
# 0.22 m apart whose pegs leave 0.10 m for the capsule's axis. The controller (2.44)
# holds the shape whatever the load, so in the first second the body is squeezed between
# the rows with forces of kilonewtons, and then works its way out across a row; its
# later contacts are intermittent.
#
# ## Penetration against $\lambda/\kappa$
#
# A contact held with force $\lambda$ penetrates $\lambda/\kappa$: the contact is a
# spring, and under a shape-holding controller a misfit is resisted by its stiffness
# alone. Each point below is one link and one peg over one save interval in which they
# touch at both ends: the depth $-g$ of `jaxsnake.kinematics.contact_gaps` at the
# interval's end against the mean force over it, divided by $\kappa$. Over 50 ms
# intervals the two agree where the contact is steady and differ where it changes fast
# (the damping and the averaging).

# %%
stiffness = float(reference.robot.environment.contact_stiffness)
gaps = np.asarray(jax.vmap(lambda x: contact_gaps(reference.robot, x))(reference.x))  # (T, K, N)
forces = np.asarray(reference.contact_forces())  # (T-1, N, K, 2)
magnitude = np.linalg.norm(forces, axis=-1).transpose(0, 2, 1)  # (T-1, K, N)
depth = -gaps[1:]
loaded = (gaps[1:] < 0) & (gaps[:-1] < 0)  # touching at both ends of the interval
print(f"deepest penetration {1e3 * depth.max():.1f} mm; largest mean force {magnitude.max():.0f} N")
print(f"largest mean force / kappa: {1e3 * magnitude.max() / stiffness:.1f} mm")
print(
    f"{int(loaded.sum())} (pair, interval) contacts; median of depth / (force / kappa): "
    f"{np.median(depth[loaded] / (magnitude[loaded] / stiffness)):.2f}"
)
fig = jsplot.new_figure(figsize=(5.5, 4.2))
ax = fig.add_subplot()
ax.loglog(1e3 * magnitude[loaded] / stiffness, 1e3 * depth[loaded], ".", ms=4)
line = np.array([1e-2, 1e2])
ax.loglog(line, line, "k--", lw=0.8, label="depth = force / κ")
ax.set(
    xlabel="mean force / κ over the interval (mm)",
    ylabel="penetration at its end (mm)",
    title="Contact penetration follows λ/κ",
)
ax.grid(alpha=0.3, which="both")
ax.legend()
fig

# %% [markdown]
# ## A gait for the peg field, by gradients through the contacts
#
# `jaxsnake.optimise_gait` maximises the average forward velocity (2.5) over the first
# 4 s (1.3 gait periods), differentiating the whole rollout, contacts included, with respect to
# the amplitude $\alpha$ and the phase shift $\delta$ ($\omega$ and the offset frozen),
# by a few Adam steps. The objective of a contact-rich rollout is rough in the gait's
# parameters, so this is a local improvement from the first gait, not a search for the
# best one.

# %%
field = js.SnakeRobot(
    N, HALF_LENGTH, MASS, friction, environment=js.Environment(pegs=peg_field(0.11))
)
result = js.optimise_gait(
    field,
    gait0,
    controller,
    js.AverageForwardVelocity(0.0, T1),
    steps=STEPS,
    x0=x0,
    bounds={
        "amplitude": (0.1, 0.8),
        "angular_frequency": None,
        "phase_shift": (0.2, 1.2),
        "offset": None,
    },
    learning_rate=0.2,
)
history = result.history
for k in range(STEPS):
    print(
        f"step {k}: alpha = {float(history.gaits.amplitude[k, 0]):.3f} rad, "
        f"delta = {float(history.gaits.phase_shift[k, 0]):.3f} rad, "
        f"average forward velocity {float(history.objective[k, 0]):.3f} m/s"
    )
best = result.gait
print(
    f"best: alpha = {float(best.amplitude):.3f} rad, delta = {float(best.phase_shift):.3f} rad, "
    f"{result.objective:.3f} m/s (from {float(history.objective[0, 0]):.3f} m/s)"
)
fig = jsplot.plot_history(result, objective_name="average forward velocity (m/s)")
fig

# %% [markdown]
# ## Forward speed against the rows' offset
#
# The same batch of layouts, with the first gait and with the optimised one: the mean
# speed towards $-x$ over the first 4 s, and how far the CM strays sideways. Where the
# rows stand beyond the body's reach, the robot stays where it is, as on open ground.

# %%
optimised = gait(best.amplitude, best.phase_shift)
batch1 = js.simulate(robots, optimised, controller, T1, x0=x0, ts=ts)
fig = jsplot.new_figure(figsize=(10, 3.6))
ax_speed, ax_drift = fig.subplots(1, 2)
for batch, name in ((batch0, "first gait (α 0.5, δ 0.6)"), (batch1, "optimised for d = 0.11 m")):
    ax_speed.plot(OFFSETS, speed_along_field(batch)[1:], "o-", label=name)
    ax_drift.plot(OFFSETS, lateral_drift(batch)[1:], "o-", label=name)
for ax in (ax_speed, ax_drift):
    ax.axvline(0.11, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("row offset d (m)")
    ax.grid(alpha=0.3)
ax_speed.axhline(speed_along_field(batch0)[0], color="k", lw=0.8, label="open ground")
ax_speed.set(ylabel="mean speed towards -x (m/s)", title="Forward speed")
ax_drift.set(ylabel="largest sideways CM drift (m)", title="Sideways drift")
ax_speed.legend(fontsize=8)
fig

# %% [markdown]
# ## On a slope, with friction that differs forward and backward
#
# No pegs now: the plane tilted by $\beta$, and Coulomb friction with the belly scales of
# `jaxsnake.DirectionalCoulombFriction` ($\mu_f$ = 0.11 towards the head, $\mu_b$ = 0.14
# towards the tail, $\mu_n$ = 0.20 across), whose normal load is $mg\cos\beta$; the slope
# pulls each link down with $mg\sin\beta$. The same gait, the robot straight at rest and
# heading along $+x$, climbing ($\mathbf d$ towards $-x$) or descending ($\mathbf d$
# towards $+x$): eight rollouts in one batch over `slope` and `downhill`. A friction law
# like this one, different forward and backward along the same axis, is beyond MuJoCo's
# contact friction, which is the same in both directions.

# %%
angles = np.radians([0.0, 2.0, 4.0, 6.0])
slopes = js.Environment(
    slope=np.concatenate([angles, angles]),
    downhill=np.concatenate([np.full(4, math.pi), np.zeros(4)]),  # climbing, descending
)
climber = js.SnakeRobot(
    N, HALF_LENGTH, MASS, js.DirectionalCoulombFriction(0.11, 0.14, 0.20), environment=slopes
)
on_slopes = js.simulate(climber, gait0, controller, T1, ts=ts)
speed = np.asarray(on_slopes.position[:, -1, 0] - on_slopes.position[:, 0, 0]) / T1
for k, angle in enumerate(np.degrees(angles)):
    print(
        f"slope {angle:3.0f} deg: climbing {speed[k]:+.3f} m/s, descending {speed[4 + k]:+.3f} m/s"
    )
fig = jsplot.new_figure(figsize=(5.5, 3.6))
ax = fig.add_subplot()
ax.plot(np.degrees(angles), speed[:4], "o-", label="climbing")
ax.plot(np.degrees(angles), speed[4:], "s-", label="descending")
ax.axhline(0.0, color="k", lw=0.8)
ax.set(
    xlabel="slope β (deg)",
    ylabel="mean velocity along +x (m/s)",
    title="Lateral undulation on a slope",
)
ax.grid(alpha=0.3)
ax.legend()
fig

# %% [markdown]
# On the level this gait moves the robot forward slowly; a slope of a few degrees
# decides the direction: descending speeds it up, and climbing it slides back down.
#
# ## What this shows, and what it does not
#
# - On isotropic viscous ground the CM of this model cannot move from rest on open
#   ground, exactly; among pegs the same robot moves by pushing on them, at speeds that
#   depend strongly and unevenly on the layout.
# - A gait whose body wave is wider than the rows allow is squeezed: under the
#   shape-holding controller (2.44), which asks for whatever joint torque the shape
#   needs, the contacts alone resist the misfit, with large forces and a penetration of
#   about force/κ.
# - Gradients through the rollout, contacts included, improve the gait for one layout
#   in a few steps; the rollouts are short (4 s, 1.3 periods, from rest), so the speeds are
#   not steady-state speeds.
# - The directional law of the slope section, a belly that slides forward more easily
#   than backward, is one that MuJoCo's contact friction, the same forward and backward
#   along an axis, cannot express.
