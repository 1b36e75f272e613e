# %% [markdown]
# # Friction identification from a noisy trajectory
#
# The viscous friction coefficients $c_t$, $c_n$ of (2.22)–(2.25) are rarely known for a
# real surface. Here we generate an "observed" trajectory with known coefficients, add
# 1 mm of Gaussian noise to the observed CM positions $\mathbf p(t_k)$, and identify
# the coefficients with `jaxsnake.fit_friction`: least squares on the positions,
#
# $$\min_{c_t, c_n}\ \frac1m\sum_k\big|\hat{\mathbf p}(t_k; c_t, c_n) -
# \mathbf p_k^{\mathrm{obs}}\big|^2,$$
#
# where $\hat{\mathbf p}$ comes from a rollout of the model (2.35) — the friction forces
# (2.16), (2.25) inside the link-angle dynamics (2.33)–(2.34) — under the gait and the
# linearising controller (2.44) that produced the observations. The gradient of the
# objective is taken through the whole Diffrax solve in reverse mode, and the fit is in
# $\log c$, so the coefficients stay positive. The Gauss–Newton standard errors come
# from one forward-mode Jacobian. We compare the recovered coefficients with the truth,
# look at the residuals and at the objective's landscape, and overlay the observed and
# the simulated paths.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): a shorter trajectory, fewer steps, a coarser landscape.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
T_OBS = 4.0 if QUICK else 10.0  # length of the observed trajectory (s)
N_OBS = 41 if QUICK else 101  # observation times
STEPS = 30 if QUICK else 150  # gradient steps of the fit
N_LANDSCAPE = 5 if QUICK else 15  # grid points per coefficient for the landscape

# %%
# %matplotlib inline
import warnings

import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot

matplotlib.rcParams["figure.dpi"] = 80
# tqdm's notebook progress bars need ipywidgets; nothing here shows a progress bar.
warnings.filterwarnings("ignore", message="IProgress not found")

# %% [markdown]
# ## The observations
#
# The true surface: $c_t$ = 1.3 N s/m, $c_n$ = 7.5 N s/m. The robot (N = 10 links,
# $l$ = 0.07 m, $m$ = 1 kg) starts at rest and straight and performs lateral undulation
# ($\alpha$ = 0.5 rad, $\omega$ = 2 rad/s, $\delta$ = 0.5 rad) under the linearising PD
# controller. Its CM position is recorded at evenly spaced times with independent
# Gaussian noise of standard deviation σ = 1 mm on each coordinate.

# %%
TRUTH = {"ct": 1.3, "cn": 7.5}
SIGMA = 1e-3  # m

robot_true = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(**TRUTH))
gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
controller = js.LinearisingPD(kp=20.0, kd=5.0)
ts = jnp.linspace(0.0, T_OBS, N_OBS)

truth = js.simulate(robot_true, gait, controller, T_OBS, ts=ts, rtol=1e-10, atol=1e-12)
rng = np.random.default_rng(2013)
observed = np.asarray(truth.position) + SIGMA * rng.normal(size=truth.position.shape)
print(
    f"{N_OBS} observations over {T_OBS:g} s; the CM travels "
    f"{float(jnp.linalg.norm(truth.position[-1])):.3f} m"
)

# %% [markdown]
# ## The fit
#
# The first guess is isotropic, $c_t = c_n$ = 3 N s/m: a surface on which the robot
# could not move at all (Sect. 2.5.3). `fit_friction` takes Levenberg–Marquardt steps by
# default, each from the residuals and their forward-mode Jacobian in the coefficients, and
# stops once a step no longer changes the coefficients.

# %%
robot_guess = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(ct=3.0, cn=3.0))
fit = js.fit_friction(robot_guess, gait, controller, ts, observed, observe="cm", steps=STEPS)

print(f"{'':4s} {'truth':>8s} {'fitted':>9s} {'std. error':>11s} {'error / s.e.':>13s}")
for name in ("ct", "cn"):
    value, error = fit.coefficients[name], fit.standard_errors[name]
    print(
        f"{name:4s} {TRUTH[name]:8.3f} {value:9.4f} {error:11.4f} {(value - TRUTH[name]) / error:+13.2f}"
    )
print(
    f"RMS position residual {1e3 * fit.rms:.3f} mm (noise sigma {1e3 * SIGMA:g} mm), "
    f"{len(fit.history.rms)} steps"
)
ratio, true_ratio = fit.coefficients["cn"] / fit.coefficients["ct"], TRUTH["cn"] / TRUTH["ct"]
print(
    f"cn / ct: truth {true_ratio:.4f}, fitted {ratio:.4f} (relative error {ratio / true_ratio - 1:+.1e}; "
    f"ct {fit.coefficients['ct'] / TRUTH['ct'] - 1:+.1e}, cn {fit.coefficients['cn'] / TRUTH['cn'] - 1:+.1e})"
)

# %%
fig = jsplot.new_figure(figsize=(12, 3.8))
ax_rms, ax_coef, ax_bar = fig.subplots(1, 3)
ax_rms.semilogy(1e3 * fit.history.rms)
ax_rms.axhline(1e3 * SIGMA, color="0.4", ls=":", label="noise σ")
ax_rms.set(xlabel="step", ylabel="RMS position residual (mm)", title="Convergence of the fit")
ax_rms.legend()
for k, (name, colour) in enumerate(zip(fit.history.names, ["tab:blue", "tab:orange"], strict=True)):
    ax_coef.plot(fit.history.coefficients[:, k], color=colour, label=f"${name[0]}_{name[1]}$")
    ax_coef.axhline(TRUTH[name], color=colour, ls=":", lw=1)
ax_coef.set(xlabel="step", ylabel="coefficient (N s/m)", title="Coefficients (dotted: truth)")
ax_coef.legend()
names = list(fit.coefficients)
ratio = [fit.coefficients[n] / TRUTH[n] for n in names]
bars = [2 * fit.standard_errors[n] / TRUTH[n] for n in names]
ax_bar.errorbar(range(len(names)), ratio, yerr=bars, fmt="o", capsize=6, label="fitted ± 2 s.e.")
ax_bar.axhline(1.0, color="0.4", ls=":", label="truth")
ax_bar.set_xticks(range(len(names)), [f"${n[0]}_{n[1]}$" for n in names])
ax_bar.set(xlim=(-0.6, len(names) - 0.4), ylabel="fitted / true", title="Recovered coefficients")
ax_bar.legend()
fig

# %% [markdown]
# ## Residuals
#
# At the fit the residuals $\hat{\mathbf p}(t_k) - \mathbf p_k^{\mathrm{obs}}$ should
# look like the noise that was added: unstructured in time and distributed as
# $\mathcal N(0, \sigma^2)$.

# %%
residual = np.asarray(fit.trajectory.position) - observed
fig = jsplot.new_figure(figsize=(12, 3.6))
ax_t, ax_h = fig.subplots(1, 2, width_ratios=[2, 1])
for k, (axis, colour) in enumerate(zip("xy", ["tab:blue", "tab:orange"], strict=True)):
    ax_t.plot(ts, 1e3 * residual[:, k], ".", color=colour, label=f"{axis}")
ax_t.axhline(0.0, color="0.4", lw=0.8)
ax_t.set(xlabel="t (s)", ylabel="residual (mm)", title="Position residuals at the fit")
ax_t.legend()
bins = np.linspace(-4, 4, 17)
ax_h.hist(1e3 * residual.ravel(), bins=bins, density=True, alpha=0.6, label="residuals")
grid = np.linspace(-4, 4, 200)
ax_h.plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), "k", label="N(0, 1 mm²)")
ax_h.set(xlabel="residual (mm)", ylabel="density (1/mm)", title="Residual distribution")
ax_h.legend(fontsize=8)
print(
    f"residual mean {1e3 * residual.mean():+.3f} mm, standard deviation {1e3 * residual.std():.3f} mm"
)
fig

# %% [markdown]
# ## The objective's landscape
#
# The RMS residual over a grid of $(c_t, c_n)$, from one batched `jaxsnake.sweep`, with
# the path of the fit. The valley runs along a line of nearly constant $c_n/c_t$: the
# ratio sets the speed and is well determined, while the overall level of friction is
# seen only through the transients. The errors of the two fitted coefficients are
# therefore strongly correlated, along the valley, and their ratio is recovered more
# precisely than either of them.

# %%
ct_grid = np.geomspace(0.4, 4.0, N_LANDSCAPE)
cn_grid = np.geomspace(2.0, 20.0, N_LANDSCAPE)
CT, CN = np.meshgrid(ct_grid, cn_grid, indexing="xy")
batch_robot = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(ct=CT.ravel(), cn=CN.ravel()))
rollouts = js.sweep(batch_robot, gait, controller, T_OBS, ts=ts, rtol=1e-8, atol=1e-10)
rms = np.sqrt(np.mean((np.asarray(rollouts.position) - observed) ** 2, axis=(1, 2))).reshape(
    CT.shape
)

fig = jsplot.new_figure(figsize=(6.8, 5))
ax = fig.add_subplot()
levels = np.geomspace(1.0, 1e3 * rms.max(), 16)  # mm; the noise floor is 1 mm
contours = ax.contourf(
    CT,
    CN,
    np.maximum(1e3 * rms, 1.0),
    levels=levels,
    norm=matplotlib.colors.LogNorm(),
    cmap="viridis",
)
ticks = [t for t in (1, 3, 10, 30, 100, 300, 1000) if t <= levels[-1]]
fig.colorbar(contours, ax=ax, ticks=ticks, format="%g", label="RMS position residual (mm)")
path = fit.history.coefficients
ax.plot(path[:, 0], path[:, 1], "w.-", ms=4, lw=1, label="fit path")
ax.plot(*path[0], "ws", label="first guess")
ax.plot(
    fit.coefficients["ct"],
    fit.coefficients["cn"],
    "o",
    mfc="none",
    mec="orange",
    ms=13,
    mew=2,
    label="fitted",
)
ax.plot(TRUTH["ct"], TRUTH["cn"], "r*", ms=10, label="truth")
ax.set(
    xscale="log",
    yscale="log",
    xlabel="$c_t$ (N s/m)",
    ylabel="$c_n$ (N s/m)",
    title="Least-squares objective over the friction coefficients",
)
for axis in (ax.xaxis, ax.yaxis):
    axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    axis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
ax.tick_params(which="minor", labelsize=7)
ax.legend(fontsize=8, loc="upper left", facecolor="0.8")
fig

# %% [markdown]
# ## Observed against simulated paths

# %%
guess = js.simulate(robot_guess, gait, controller, T_OBS, ts=ts, rtol=1e-10, atol=1e-12)
fig = jsplot.new_figure(figsize=(11, 4.2))
ax = fig.add_subplot()
fitted_xy = np.asarray(fit.trajectory.position)
for k in np.linspace(0, N_OBS - 1, 5).astype(int):
    jsplot.draw_snake(
        ax, fit.robot, fit.trajectory.x[k], color="tab:orange", alpha=0.3, show_heading=False
    )
ax.plot(
    fitted_xy[:, 0],
    fitted_xy[:, 1],
    "tab:orange",
    lw=1.5,
    zorder=5,
    label=f"fitted: $c_t$ = {fit.coefficients['ct']:.3f}, $c_n$ = {fit.coefficients['cn']:.3f} N s/m",
)
ax.plot(observed[:, 0], observed[:, 1], "k.", ms=3, zorder=6, label="observed CM (1 mm noise)")
ax.plot(
    guess.position[:, 0],
    guess.position[:, 1],
    "x",
    color="tab:gray",
    ms=8,
    zorder=6,
    label="first guess $c_t = c_n$ = 3 N s/m: the CM stays at the origin",
)
ax.set_aspect("equal")
ax.set(
    xlabel="x (m)",
    ylabel="y (m)",
    title="CM path: observations and the fitted model (robot at five instants)",
)
ax.legend(fontsize=8, loc="upper left")
fig
