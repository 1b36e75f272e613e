# %% [markdown]
# # Gait maps: speed and cost of transport over gait and friction parameters
#
# How fast does lateral undulation,
# $\phi_{i,\mathrm{ref}}(t) = \alpha\sin(\omega t + (i-1)\delta)$, move the robot, and at
# what cost? This notebook maps, with `jaxsnake.grid_sweep` (the rollouts of a grid
# integrated side by side in one compiled batch):
#
# 1. the average forward velocity — the CM displacement along the heading $\bar\theta$
#    (2.2) per time, the time average of $\bar v_t$ (2.5) — and the cost of transport
#    (absolute actuator energy per weight and distance) over the amplitude $\alpha$ and
#    the phase shift $\delta$;
# 2. the same over the viscous friction coefficients $c_t$, $c_n$ of (2.22)–(2.25):
#    the robot goes forward only when $c_n > c_t$, stands still under isotropic friction
#    (2.20)–(2.21), and goes *backward* when $c_n < c_t$;
# 3. Coulomb friction (2.17)–(2.19) against viscous friction, and the smoothed Coulomb
#    law, $\mathrm{sgn}(v) \to \tanh(v/\varepsilon)$, against the exact one as
#    $\varepsilon \to 0$.
#
# The robot is the book's kind: N = 10 links, $l$ = 0.07 m, $m$ = 1 kg, started at rest
# and straight, its joints driven by the linearising controller (2.44) with PD gains
# $k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹. Measures are averaged over the end of each rollout, after
# the start-up transient.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): coarser grids and shorter rollouts.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
T1 = 8.0 if QUICK else 20.0  # rollout horizon (s)
WINDOW = 3.0 if QUICK else 10.0  # averaging window at the end (s)
N_GRID = 4 if QUICK else 16  # grid points per gait parameter
N_LINE = 16 if QUICK else 64  # points of the c_n / c_t line
N_FRICTION = 4 if QUICK else 8  # grid points per friction coefficient
N_AMPLITUDE = 16  # amplitudes compared under Coulomb and viscous friction
CHUNK = 16 if QUICK else 64  # rollouts per batched solve (one compilation serves all)
SMOOTHING = [1e-1, 1e-2, 1e-3] if QUICK else [1e-1, 3e-2, 1e-2, 3e-3, 1e-3]

# %%
# %matplotlib inline
import time
import warnings

import diffrax
import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot

matplotlib.rcParams["figure.dpi"] = 80
# tqdm's notebook progress bars need ipywidgets; the sweeps here show no progress bar.
warnings.filterwarnings("ignore", message="IProgress not found")

robot = js.SnakeRobot(
    n_links=10, half_length=0.07, mass=1.0, friction=js.ViscousFriction(ct=1.0, cn=10.0)
)
gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
controller = js.LinearisingPD(kp=20.0, kd=5.0)

# %% [markdown]
# ## Amplitude and phase shift
#
# A grid over $\alpha \in [0.1, 1.0]$ rad and $\delta \in [0.1, 1.5]$ rad at
# $\omega$ = 2 rad/s, with $c_t$ = 1, $c_n$ = 10 N s/m.

# %%
grid = {
    "amplitude": np.linspace(0.1, 1.0, N_GRID),
    "phase_shift": np.linspace(0.1, 1.5, N_GRID),
}
start = time.perf_counter()
gait_map = js.grid_sweep(robot, gait, controller, T1, grid=grid, window=WINDOW, chunk_size=CHUNK)
print(
    f"{gait_map['success'].size} rollouts in {time.perf_counter() - start:.1f} s, "
    f"all succeeded: {bool(gait_map['success'].all())}"
)
best = gait_map["average_forward_velocity"].argmax(...)
print(
    f"fastest: {float(gait_map['average_forward_velocity'][best]):.3f} m/s at "
    f"amplitude {float(gait_map.amplitude[best['amplitude']]):.2f} rad, "
    f"phase shift {float(gait_map.phase_shift[best['phase_shift']]):.2f} rad"
)

# %%
fig = jsplot.new_figure(figsize=(12, 4.8))
ax_v, ax_c = fig.subplots(1, 2)
jsplot.plot_sweep_heatmap(gait_map, "average_forward_velocity", ax=ax_v)
jsplot.plot_sweep_heatmap(gait_map, "cost_of_transport", ax=ax_c)
# The cost of transport spans decades (it diverges where the robot barely moves).
cot = gait_map["cost_of_transport"].values
ax_c.collections[0].set_norm(matplotlib.colors.LogNorm(np.nanmin(cot), np.nanmax(cot)))
fig

# %% [markdown]
# The speed peaks at an intermediate amplitude and phase shift; at large amplitudes and
# small phase shifts the body coils and the robot even drifts backwards. The cost of
# transport is lowest at small amplitudes, where the robot is slow, and largest where it
# hardly moves. Along the line $\delta \approx 0.5$ rad of the map:

# %%
fig = jsplot.new_figure(figsize=(12, 3.8))
axes = fig.subplots(1, 3)
k = int(np.argmin(np.abs(gait_map.phase_shift.values - 0.5)))
line = gait_map.isel(phase_shift=slice(k, k + 1))
for ax, variable in zip(
    axes, ["average_forward_velocity", "mean_power", "cost_of_transport"], strict=True
):
    jsplot.plot_sweep_line(line, variable, x="amplitude", ax=ax)
fig

# %% [markdown]
# ## Friction anisotropy
#
# The ratio $c_n/c_t$ from 0.1 to 100 at $c_t$ = 1 N s/m, with the gait above
# ($\alpha$ = 0.5 rad, $\delta$ = 0.5 rad), then a grid over both coefficients. At
# $c_n = c_t$ the net friction force is $-cN\dot{\mathbf p}$ and the robot, started at
# rest, does not move at all (Sect. 2.5.3).

# %%
anisotropy = js.grid_sweep(
    robot,
    gait,
    controller,
    T1,
    grid={"cn": np.logspace(-1, 2, N_LINE)},
    window=WINDOW,
    chunk_size=CHUNK,
)
v = anisotropy["average_forward_velocity"]
iso = int(np.argmin(np.abs(np.log(anisotropy.cn.values))))
print(
    f"at cn/ct = {float(anisotropy.cn[iso]):.3f}: {float(v[iso]):+.2e} m/s;  "
    f"at cn/ct = 0.1: {float(v[0]):+.3f} m/s;  at cn/ct = 100: {float(v[-1]):+.3f} m/s"
)

fig = jsplot.new_figure(figsize=(12, 3.8))
axes = fig.subplots(1, 2)
jsplot.plot_sweep_line(anisotropy, "average_forward_velocity", ax=axes[0])
jsplot.plot_sweep_line(anisotropy, "cost_of_transport", ax=axes[1])
for ax in axes:
    ax.set_xscale("log")
    ax.axvline(1.0, color="0.5", ls=":", lw=1)
    ax.set_xlabel("$c_n / c_t$ (with $c_t$ = 1 N s/m)")
axes[0].axhline(0.0, color="0.5", lw=0.8)
# At c_n = c_t the robot does not move, so its cost of transport is unbounded.
axes[1].set(yscale="log", ylim=(0.05, 20))
axes[1].annotate("unbounded at $c_n = c_t$", (1.0, 20), xytext=(1.3, 8), fontsize=8)
fig

# %%
coefficients = np.logspace(-0.5, 1.5, N_FRICTION)
friction_map = js.grid_sweep(
    robot,
    gait,
    controller,
    T1,
    grid={"ct": coefficients, "cn": coefficients},
    window=WINDOW,
    chunk_size=CHUNK,
)
fig = jsplot.plot_sweep_heatmap(friction_map, "average_forward_velocity", x="ct", y="cn")
ax = fig.axes[0]
ax.set_xscale("log")
ax.set_yscale("log")
ax.plot(coefficients, coefficients, color="k", ls=":", lw=1, label="isotropic, $c_n = c_t$")
ax.legend(loc="lower right", fontsize=8)
fig

# %% [markdown]
# The map is nearly constant along lines of constant ratio $c_n/c_t$ (parallel to the
# dotted diagonal): with the joints driven kinematically, the ratio of the friction
# coefficients, more than their size, sets the speed. Above the diagonal the robot goes
# forward (towards its head), below it backward.
#
# ## Coulomb against viscous friction
#
# Coulomb friction (2.17) with $\mu_t$ = 0.1, $\mu_n$ = 0.5 on the same robot, with the
# sign function smoothed to $\tanh(v/\varepsilon)$, $\varepsilon$ = 0.01 m/s, against
# the viscous law over the amplitude. `jaxsnake` picks the implicit `Kvaerno5` for
# smoothed Coulomb friction (its slope $mg\mu/\varepsilon$ near zero velocity can make
# the problem stiff); under the linearising controller and at these $\varepsilon$ the
# explicit `Tsit5` takes fewer steps, so we pass it.

# %%
coulomb_robot = js.SnakeRobot(10, 0.07, 1.0, js.CoulombFriction(mu_t=0.1, mu_n=0.5, smoothing=0.01))
amplitudes = {"amplitude": np.linspace(0.1, 1.0, N_AMPLITUDE)}
by_law = {
    "viscous, $c_t$ = 1, $c_n$ = 10 N s/m": js.grid_sweep(
        robot, gait, controller, T1, grid=amplitudes, window=WINDOW, chunk_size=CHUNK
    ),
    r"Coulomb, $\mu_t$ = 0.1, $\mu_n$ = 0.5, $\varepsilon$ = 0.01 m/s": js.grid_sweep(
        coulomb_robot,
        gait,
        controller,
        T1,
        grid=amplitudes,
        window=WINDOW,
        chunk_size=CHUNK,
        solver=diffrax.Tsit5(),
    ),
}
fig = jsplot.new_figure(figsize=(12, 3.8))
axes = fig.subplots(1, 3)
for (name, data), marker in zip(by_law.items(), "os", strict=True):
    for ax, variable in zip(
        axes, ["average_forward_velocity", "mean_power", "cost_of_transport"], strict=True
    ):
        ax.plot(data.amplitude, data[variable], marker=marker, ms=4, label=name)
for ax, label in zip(
    axes,
    ["average forward velocity (m/s)", "mean actuator power (W)", "cost of transport"],
    strict=True,
):
    ax.set(xlabel="amplitude (rad)", ylabel=label, title=label.split(" (")[0].capitalize())
    ax.grid(alpha=0.3)
axes[2].set_yscale("log")
axes[0].legend(fontsize=8)
fig

# %% [markdown]
# Coulomb friction does not vanish at low speed. Every link that slides along itself
# pays the full tangential force $\mu_t mg$, while the forward push comes from the normal
# force $\mu_n mg$ on links at an angle to the direction of travel, which grows with the
# amplitude. Below an amplitude of about 0.25 rad the push cannot overcome the drag and
# the robot hardly moves, so its cost of transport soars; above it the robot is faster
# than under this viscous law, at a higher power. Viscous friction, which scales with the
# speed in both directions, has no such threshold.
#
# ## Smoothed against exact Coulomb friction
#
# A short rollout of one gait period ($2\pi/\omega$ = 3.14 s) from rest, for several
# smoothing scales $\varepsilon$ and with the exact sign function. The exact law is
# discontinuous wherever a link's tangential or normal velocity changes sign, and set-valued
# where it is zero, where a link sticks. An adaptive explicit solver must shrink its step at
# every crossing and cannot hold a link stuck; `jaxsnake` therefore integrates the exact law
# by default with `MoreauTimeStepping`, an implicit time-stepping scheme that solves each
# step's friction impulse as a small convex problem (stick and slip included) at a constant
# step $h$ (first order in $h$). The smoothed law is smooth, so Tsit5 takes it; its speed
# converges to the exact one as $\varepsilon \to 0$, at the cost of ever more steps (its
# slope $mg\mu/\varepsilon$ bounds an explicit step).

# %%
period = 2 * np.pi / 2.0
ts_short = jnp.linspace(0.0, period, 101)


def run(friction, **options):
    return js.simulate(
        js.SnakeRobot(10, 0.07, 1.0, friction), gait, controller, period, ts=ts_short, **options
    )


smoothed = {}
for eps in SMOOTHING:
    smoothed[eps] = run(js.CoulombFriction(0.1, 0.5, smoothing=eps), solver=diffrax.Tsit5())
STEPS = [4e-3, 2e-3, 1e-3] if QUICK else [4e-3, 2e-3, 1e-3, 5e-4]
exact_runs = {h: run(js.CoulombFriction(0.1, 0.5), dt0=h) for h in [*STEPS, 1e-4]}

speed = lambda tr: float(jnp.linalg.norm(tr.position[-1] - tr.position[0]) / period)
v_exact = speed(exact_runs[1e-4])  # the finest step as the reference
print(f"{'friction':34s} {'steps':>8s} {'speed (m/s)':>12s} {'vs exact':>10s}")
for eps, tr in smoothed.items():
    v, label = speed(tr), f"smoothed, eps = {eps:g} m/s (Tsit5)"
    print(f"{label:34s} {int(tr.num_steps):8d} {v:12.5f} {v - v_exact:+10.2e}")
for h, tr in exact_runs.items():
    v, label = speed(tr), f"exact, h = {1e3 * h:g} ms"
    print(f"{label:34s} {int(tr.num_steps):8d} {v:12.5f} {v - v_exact:+10.2e}")

# %%
fig = jsplot.new_figure(figsize=(12, 4))
ax_conv, ax_steps, ax_path = fig.subplots(1, 3)
eps = np.array(list(smoothed))
errors = np.array([abs(speed(tr) - v_exact) for tr in smoothed.values()])
ax_conv.loglog(eps, errors, "o-", label="smoothed: |v(ε) − v(exact)| against ε (m/s)")
h_values = np.array(STEPS)
h_errors = np.array([abs(speed(exact_runs[h]) - v_exact) for h in STEPS])
ax_conv.loglog(h_values, h_errors, "s-", color="tab:red", label="exact: |v(h) − v(exact)| against h (s)")
ax_conv.set(
    xlabel="smoothing ε (m/s), or step h (s)",
    ylabel="speed difference (m/s)",
    title="Convergence of the speed over one period",
)
ax_conv.legend(fontsize=7)
names = [f"ε={e:g}" for e in eps] + [f"exact\nh={1e3 * h:g} ms" for h in STEPS]
steps = [int(tr.num_steps) for tr in [*smoothed.values(), *(exact_runs[h] for h in STEPS)]]
ax_steps.bar(
    range(len(steps)), steps, color=["tab:blue"] * len(smoothed) + ["tab:red"] * len(STEPS)
)
ax_steps.set_xticks(range(len(steps)), names, fontsize=7)
ax_steps.set(
    yscale="log",
    ylabel="solver steps",
    title="Solver steps for one period\n(blue: Tsit5, rtol 1e-6; red: MoreauTimeStepping)",
)
for (e, tr), colour in zip(
    smoothed.items(),
    matplotlib.colormaps["viridis"](np.linspace(0, 0.85, len(smoothed))),
    strict=True,
):
    ax_path.plot(tr.position[:, 0], tr.position[:, 1], color=colour, label=f"ε = {e:g} m/s")
exact = exact_runs[1e-4]
ax_path.plot(exact.position[:, 0], exact.position[:, 1], "r--", label="exact")
ax_path.set(xlabel="x (m)", ylabel="y (m)", title="CM path over one period")
ax_path.set_aspect("equal", adjustable="datalim")
ax_path.legend(fontsize=7)
fig
