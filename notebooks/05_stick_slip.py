# %% [markdown]
# # Stick and slip under exact Coulomb friction
#
# Under the Coulomb law (2.17)–(2.19) the friction force on link $i$ is
# $-mg\,\mathrm{diag}(\mu_t, \mu_n)\,\mathrm{sgn}(\mathbf v_i^{\mathrm{link},i})$, with
# $\mathbf v_i^{\mathrm{link},i} = (v_t, v_n)$ the link's CM velocity (2.12) in its own
# frame (2.3): $v_t$ along the link (tangential), $v_n$ across it (normal). Where a
# component is zero the sign is set-valued, and the force may take any value within
# $\pm mg\mu$: the link *sticks* in that direction. `jaxsnake` resolves this exactly by
# default, with the implicit time-stepping scheme `jaxsnake.MoreauTimeStepping` (a constant
# step, 1 ms by default), which holds a stuck component within $|v| < 10^{-8}$ m/s.
#
# This notebook shows
#
# 1. the exact law against the smoothed one, $\mathrm{sgn}(v) \to \tanh(v/\varepsilon)$,
#    on a straight robot sliding to rest: the exact law stops it at $t = v_0/(\mu_t g)$,
#    the smoothed law only decays towards rest;
# 2. which links of the book's robot stick, along or across, over one gait period of
#    lateral undulation (`jaxsnake.plot.plot_stick_slip`);
# 3. each link's fraction of the period stuck (`jaxsnake.plot.stick_fractions`).
#
# The robot: N = 10 links, $l$ = 0.07 m, $m$ = 1 kg, $\mu_t$ = 0.1, $\mu_n$ = 1, its
# joints driven by the linearising controller (2.44) with $k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): one gait period of start-up instead of two.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
START_UP_PERIODS = 1 if QUICK else 2  # gait periods simulated before the one shown

# %%
# %matplotlib inline
import math

import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot

matplotlib.rcParams["figure.dpi"] = 80

G = 9.81
MU_T, MU_N = 0.1, 1.0
STEP = 0.002  # the scheme's constant step (its dt0); save times on its grid show exact stick
controller = js.LinearisingPD(kp=20.0, kd=5.0)


def robot_on(friction):
    return js.SnakeRobot(n_links=10, half_length=0.07, mass=1.0, friction=friction)


# %% [markdown]
# ## Exact against smoothed: a sliding robot comes to rest
#
# The robot, straight and with its joints held at zero (the still gait
# `LateralUndulation(0, 1, 0)`), is thrown along its axis at $v_0$ = 0.5 m/s. It slides
# as a rigid body; every link pays $\mu_t mg$, so it decelerates at $\mu_t g$ and, under
# the exact law, stops at $t = v_0/(\mu_t g)$ = 0.51 s and stays at rest. A smoothed law
# never stops it: near rest its force is $-\mu_t mg\,v/\varepsilon$, a viscous drag, so
# the speed decays exponentially at the rate $\mu_t g/\varepsilon$, however small
# $\varepsilon$ (fast for a small one: at $\varepsilon$ = 1 mm/s the rate is 981 s⁻¹).

# %%
n = 10
v0 = 0.5
x0 = jnp.zeros(2 * n + 4).at[2 * n + 2].set(v0)  # CM velocity (v0, 0): along the links
still = js.LateralUndulation(0.0, 1.0, 0.0)
ts_slide = jnp.arange(0.0, 1.0 + 1e-12, STEP)
slides = {
    "exact (MoreauTimeStepping, h = 2 ms)": js.simulate(
        robot_on(js.CoulombFriction(MU_T, MU_N)),
        still,
        controller,
        ts_slide[-1],
        x0=x0,
        ts=ts_slide,
        dt0=STEP,
    )
}
# Tight tolerances, so that the smoothed law's exponential tail is resolved far below 1e-8.
for eps in (5e-2, 1e-2):
    slides[f"smoothed, ε = {eps:g} m/s"] = js.simulate(
        robot_on(js.CoulombFriction(MU_T, MU_N, smoothing=eps)),
        still,
        controller,
        ts_slide[-1],
        x0=x0,
        ts=ts_slide,
        rtol=1e-10,
        atol=1e-14,
    )
stop = v0 / (MU_T * G)
t = np.asarray(ts_slide)
print(f"analytic stop of the exact law: t = v0 / (mu_t g) = {stop:.4f} s")
for name, trajectory in slides.items():
    speed = np.asarray(trajectory.velocity[:, 0])
    print(
        f"{name:38s} speed at t = 0.6 s: {speed[t >= 0.6][0]:9.2e} m/s, at 1 s: {speed[-1]:9.2e} m/s"
    )

# %%
fig = jsplot.new_figure(figsize=(11, 3.8))
ax_lin, ax_log = fig.subplots(1, 2)
floor = 1e-12  # the exact law's speed at rest is below the stick band; drawn at this floor
for (name, trajectory), style in zip(slides.items(), ["-", "--", ":"], strict=True):
    speed = np.asarray(trajectory.velocity[:, 0])
    ax_lin.plot(t, speed, style, lw=1.6, label=name)
    ax_log.semilogy(t, np.maximum(np.abs(speed), floor), style, lw=1.6, label=name)
for ax in (ax_lin, ax_log):
    ax.axvline(stop, color="0.5", lw=0.8, ls="-.")
    ax.set(xlabel="time t (s)")
    ax.grid(alpha=0.3)
ax_lin.plot(t, np.maximum(v0 - MU_T * G * t, 0.0), color="k", lw=0.7, label="$v_0 - \\mu_t g t$")
ax_lin.set(ylabel="CM speed along the links (m/s)", title="Sliding to rest")
ax_lin.legend(fontsize=8)
ax_log.axhline(1e-8, color="tab:red", lw=0.8, ls=":")
ax_log.annotate("stick band of the scheme, 1e-8 m/s", (0.02, 1.6e-8), color="tab:red", fontsize=8)
ax_log.annotate("below 1e-12 m/s (the exact law: 0)", (0.6, 2.5e-12), fontsize=8)
ax_log.set(
    ylabel="|speed| (m/s), log scale",
    ylim=(floor / 3, 1.0),
    title="The exact law stops; the smoothed law only decays",
)
fig

# %% [markdown]
# ## Which links stick over a gait period
#
# Lateral undulation $\phi_{i,\mathrm{ref}} = \alpha\sin(\omega t + (i-1)\delta)$ with
# $\alpha$ = 0.4 rad, $\omega$ = 2 rad/s (period $\pi$ s), $\delta$ = 0.6 rad, from rest,
# saved at every step of the scheme; the raster shows the last period, after the
# start-up transient. `plot_stick_slip` takes each link's link-frame velocity in the
# frames where the scheme imposes stick, those of the step's midpoint configuration
# $\mathbf q - \tfrac h2\dot{\mathbf q}$ (see its docstring): the save times must lie on
# the step grid and `dt0` must be the step the rollout used.

# %%
gait = js.LateralUndulation(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)
period = 2 * math.pi / 2.0
ts = jnp.arange(0.0, (START_UP_PERIODS + 1) * period + 1e-12, STEP)
trajectory = js.simulate(
    robot_on(js.CoulombFriction(MU_T, MU_N)), gait, controller, ts[-1], ts=ts, dt0=STEP
)
t_end = float(ts[-1])
window = (t_end - period, t_end)
print(
    f"average forward velocity over the last period: "
    f"{float(trajectory.average_forward_velocity(1)):.3f} m/s "
    f"(the body wave moves at 2l ω / δ = {2 * 0.07 * 2.0 / 0.6:.3f} m/s)"
)
fig = jsplot.plot_stick_slip(trajectory, window=window, dt0=STEP)
fig

# %% [markdown]
# No link ever sticks along itself: each slides forward along its axis at about the
# speed of the body wave. Across, every link sticks for part of the period, in patches
# that travel from head to tail with the wave, and while it slides sideways it does so
# at a millimetre per second or less: with $\mu_n = 10\,\mu_t$ the links move almost like
# wheels rolling along the body curve.
#
# ## Per-link stick fractions

# %%
fractions = jsplot.stick_fractions(trajectory, window=window, dt0=STEP)
end_of_step = jsplot.stick_fractions(trajectory, window=window, dt0=0.0)
print("link   stuck across   stuck along   at rest   (stuck across in end-of-step frames)")
for i in range(n):
    print(
        f"{i + 1:4d}   {fractions['across'][i]:12.1%}   {fractions['along'][i]:11.1%}"
        f"   {fractions['both'][i]:7.1%}   ({end_of_step['across'][i]:.1%})"
    )

fig = jsplot.new_figure(figsize=(8, 3.4))
ax = fig.add_subplot()
links = np.arange(1, n + 1)
ax.bar(
    links - 0.2,
    100 * fractions["across"],
    0.4,
    color="tab:blue",
    label="stuck across, $|v_n|$ < 1e-6 m/s",
)
ax.bar(
    links + 0.2,
    100 * fractions["along"],
    0.4,
    color="tab:orange",
    label="stuck along, $|v_t|$ < 1e-6 m/s",
)
ax.set(
    xlabel="link i (1 tail … 10 head)",
    ylabel="time stuck (% of the period)",
    xticks=links,
    title="Each link's fraction of the gait period stuck",
)
ax.grid(axis="y", alpha=0.3)
ax.legend(fontsize=8)
fig

# %% [markdown]
# The numbers are those of the raster: `stick_masks` gives the masks themselves, and the
# link-frame velocities, as arrays. The last column shows why the frames matter: taken
# in the end-of-step link frames (`dt0=0`), a link that sticks across while it slides
# along at $v_t$ seems to creep sideways at about $\tfrac h2\dot\theta_i v_t \approx
# 10^{-4}$ m/s, above the threshold, and almost nothing would count as stuck.
