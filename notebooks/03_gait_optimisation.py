# %% [markdown]
# # Gait optimisation with gradients through the rollout, against CMA-ES
#
# The two benchmark problems of `jaxsnake.benchmark_problem`: a robot of
# N = 10 links ($l$ = 0.07 m, $m$ = 1 kg) on viscous friction $c_t$ = 1, $c_n$ = 10 N s/m
# (2.22)–(2.25), its joints driven by the linearising PD controller (2.44)
# ($k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹), started at rest and straight. Maximise the average
# speed of the CM, $v = |\mathbf p(20) - \mathbf p(10)| / (10\ \mathrm{s})$, subject to a
# mean absolute actuator power $\bar P = \frac1{10}\int_{10}^{20}\sum_i|u_i\dot\phi_i|\,dt
# \le$ 1 W:
#
# - **G3**: lateral undulation $\phi_{i,\mathrm{ref}} = \alpha\sin(\omega t +
#   (i-1)\delta)$, three parameters $(\alpha, \omega, \delta)$ within bounds;
# - **G19**: one sinusoid per joint, $\phi_{i,\mathrm{ref}} = a_i\sin(\omega t +
#   \psi_i)$: 9 amplitudes, 9 phases and one frequency.
#
# `jaxsnake.optimise_gait` differentiates the whole closed-loop rollout of the model
# (2.35) with respect to the gait's parameters (reverse mode through the Diffrax solve)
# and steps with an optax optimiser; the power limit is handled by an augmented
# Lagrangian and the bounds by reparameterisation. We compare it with CMA-ES (the `cma`
# package), a gradient-free evolution strategy, on the same objective and constraint,
# evaluating each of its populations as one batch with `jaxsnake.sweep`. Both start from
# the benchmark's initial gait. Finally the best gait is animated.

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): few gradient steps, few CMA-ES generations.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
STEPS = {"G3": 12, "G19": 10} if QUICK else {"G3": 60, "G19": 100}  # gradient steps
GENERATIONS = {"G3": 4, "G19": 4} if QUICK else {"G3": 40, "G19": 80}  # CMA-ES generations
FRAMES = 12 if QUICK else 64  # frames of the animation
MAP = 3 if QUICK else 24  # the Coulomb speed map: MAP x MAP gaits
SQP_STEPS = 3 if QUICK else 40  # SLSQP's rollouts on G3C

# %%
# %matplotlib inline
import tempfile
import time
import warnings

import cma
import jax.numpy as jnp
import matplotlib
import numpy as np
from IPython.display import Image

import jaxsnake as js
import jaxsnake.plot as jsplot

matplotlib.rcParams["figure.dpi"] = 80
# tqdm's notebook progress bars need ipywidgets; nothing here shows a progress bar.
warnings.filterwarnings("ignore", message="IProgress not found")

# %% [markdown]
# ## The problems
#
# `jaxsnake.benchmark_problem` returns everything `optimise_gait` needs: the robot, the
# initial gait, the controller, the objective, the constraints and the bounds. The initial gait
# ($\alpha$ = 0.5 rad, $\omega$ = 1.5 rad/s, $\delta$ = 0.6 rad) draws slightly more
# than 1 W.

# %%
problems = {name: js.benchmark_problem(name) for name in ("G3", "G19")}
robot, gait0, controller, objective, constraints, bounds = problems["G3"]
(power,) = constraints
print(f"objective:  {objective}")
print(
    f"constraint: mean absolute power over [{power.t_start:g}, {power.t_end:g}] s "
    f"at most {float(power.max_power):g} W"
)
for name, problem in problems.items():
    print(f"{name}: {type(problem[1]).__name__}, bounds {problem[5]}")

# %% [markdown]
# ## Gradient steps with optax
#
# Each step is one rollout and its reverse-mode pass. The default optimiser is Adam
# with a cosine-decayed learning rate; the result is the best *feasible* iterate.
# (`starts=K` would draw K initial gaits inside the bounds and optimise them together as
# one batch.)

# %%
results = {}
for name, (robot, gait0, controller, objective, constraints, bounds) in problems.items():
    start = time.perf_counter()
    results[name] = js.optimise_gait(
        robot,
        gait0,
        controller,
        objective,
        constraints=constraints,
        bounds=bounds,
        steps=STEPS[name],
    )
    r = results[name]
    print(
        f"{name}: {STEPS[name]} steps in {time.perf_counter() - start:.1f} s (with compilation); "
        f"best speed {r.objective:.4f} m/s at step {r.best_step}, "
        f"power {r.constraints[0] + 1.0:.4f} W, feasible {bool(r.feasible)}"
    )
h = results["G3"].history  # its first row is the initial gait
print(
    f"initial gait (the same for both): speed {h.objective[0, 0]:.4f} m/s, "
    f"mean power {h.constraints[0, 0, 0] + 1.0:.3f} W"
)
g3 = results["G3"].gait
print(
    f"G3 optimum: amplitude {float(g3.amplitude):.3f} rad, angular frequency "
    f"{float(g3.angular_frequency):.3f} rad/s, phase shift {float(g3.phase_shift):.3f} rad"
)

# %% [markdown]
# ## CMA-ES on the same problem
#
# CMA-ES minimises the exact penalty function $-v + \mu\max(0, \bar P/P_{max} - 1)$,
# with $\bar P$ the mean power of `MeanPowerLimit`, $P_{max}$ = 1 W and $\mu$ = 1 m/s,
# several times the limit's Lagrange multiplier, so that its minimiser is the constrained
# optimum; only feasible evaluations count as found. It searches the bounded parameters
# scaled to [0, 1] (`cma`'s boundary transformation) and the free G19 phases in units of
# π rad, from the benchmark's initial gait with an initial step of 0.25, with its default
# population. Each generation is one `jaxsnake.sweep` of the population, and the
# objective and the constraint are the very objects `optimise_gait` used, evaluated on
# each rollout. (`benchmarks/optimisation.py` runs the same comparison with more steps,
# starts and seeds.)

# %%
PENALTY = 1.0  # m/s per unit of relative excess power, P / P_max - 1


def scale(bound, y):
    return bound[0] + (bound[1] - bound[0]) * y


def encode(name, gait, bounds):
    # CMA-ES coordinates: bounded parameters scaled to [0, 1], free phases in units of pi rad
    unit = lambda key, v: (np.asarray(v) - bounds[key][0]) / (bounds[key][1] - bounds[key][0])
    if name == "G3":
        return np.array(
            [unit(k, getattr(gait, k)) for k in ("amplitude", "angular_frequency", "phase_shift")]
        )
    return np.concatenate(
        [
            unit("amplitudes", gait.amplitudes),
            np.asarray(gait.phases) / np.pi,
            [unit("angular_frequency", gait.angular_frequency)],
        ]
    )


def decode(name, X, gait0, bounds):
    # a batch of gaits, one per row of X
    if name == "G3":
        return js.LateralUndulation(
            scale(bounds["amplitude"], X[:, 0]),
            scale(bounds["angular_frequency"], X[:, 1]),
            scale(bounds["phase_shift"], X[:, 2]),
            gait0.offset,
        )
    n = gait0.amplitudes.shape[0]
    return js.JointGait(
        scale(bounds["amplitudes"], X[:, :n]),
        np.pi * X[:, n : 2 * n],
        scale(bounds["angular_frequency"], X[:, -1]),
        np.broadcast_to(gait0.offsets, (len(X), n)),
    )


def cma_es(name, generations, seed=1):
    robot, gait0, controller, objective, constraints, bounds = problems[name]
    (power,) = constraints
    ts = jnp.asarray(sorted(set(objective.times) | set(power.times)))
    x0 = encode(name, gait0, bounds)
    bounded = np.ones(len(x0), bool)
    bounded[9:18] = name != "G19"  # the G19 phases are free
    lower = [0.0 if b else None for b in bounded]
    upper = [1.0 if b else None for b in bounded]
    es = cma.CMAEvolutionStrategy(x0, 0.25, {"bounds": [lower, upper], "seed": seed, "verbose": -9})

    def evaluate(X):  # one sweep of the population: speeds and constraint values
        rollouts = js.sweep(robot, decode(name, X, gait0, bounds), controller, float(ts[-1]), ts=ts)
        return np.asarray(jax.vmap(objective)(rollouts)), np.asarray(jax.vmap(power)(rollouts))

    evaluate(np.tile(x0, (es.popsize, 1)))  # compile before the clock starts
    best, history, start = (-np.inf, None), [], time.perf_counter()
    for _ in range(generations):
        X = np.asarray(es.ask())
        speed, g = evaluate(X)
        es.tell(list(X), list(-speed + PENALTY * np.maximum(g / float(power.max_power), 0.0)))
        feasible = (g <= 0) & np.isfinite(speed)
        if feasible.any() and speed[feasible].max() > best[0]:
            k = np.flatnonzero(feasible)[np.argmax(speed[feasible])]
            best = (float(speed[k]), X[k])
        history.append((len(X), best[0], time.perf_counter() - start))
    return best, np.array(history)


cma_results = {}
for name in ("G3", "G19"):
    (speed, x), history = cma_es(name, GENERATIONS[name])
    cma_results[name] = (speed, x, history)
    print(
        f"{name}: CMA-ES, {GENERATIONS[name]} generations of {int(history[0, 0])} rollouts in "
        f"{history[-1, 2]:.1f} s after compilation; best feasible speed {speed:.4f} m/s"
    )


# %% [markdown]
# ## Histories
#
# The best feasible speed found so far against the number of rollouts (a gradient step
# counts as one rollout, though its reverse pass costs a few more; a CMA-ES generation
# costs one rollout per member of its population) and against the wall-clock time after
# compilation. The thin line is the objective at every gradient iterate, feasible or
# not: the augmented Lagrangian lets the iterates cross the power limit and pulls them
# back.


# %%
def best_so_far(values):
    out = np.maximum.accumulate(np.where(np.isfinite(values), values, -np.inf))
    return np.where(np.isfinite(out), out, np.nan)


fig = jsplot.new_figure(figsize=(12, 7))
axes = fig.subplots(2, 2)
for row, name in zip(axes, ("G3", "G19"), strict=True):
    h = results[name].history
    speed = np.where(h.feasible[:, 0], h.objective[:, 0], -np.inf)
    steps = np.arange(1, len(speed) + 1)
    _, _, ch = cma_results[name]
    row[0].plot(
        steps, h.objective[:, 0], color="tab:blue", lw=0.7, alpha=0.5, label="optax iterates"
    )
    row[0].plot(steps, best_so_far(speed), color="tab:blue", lw=2, label="optax, best feasible")
    row[0].plot(
        np.cumsum(ch[:, 0]), ch[:, 1], color="tab:orange", lw=2, label="CMA-ES, best feasible"
    )
    row[1].plot(
        h.wall_time - h.wall_time[0], best_so_far(speed), color="tab:blue", lw=2, label="optax"
    )
    row[1].plot(ch[:, 2], ch[:, 1], color="tab:orange", lw=2, label="CMA-ES")
    row[0].set(
        xscale="log",
        xlabel="rollouts",
        ylabel="speed (m/s)",
        title=f"{name}: speed at most 1 W, against rollouts",
    )
    row[1].set(
        xlabel="wall-clock time after compilation (s)",
        ylabel="best feasible speed (m/s)",
        title=f"{name}: against time",
    )
    lows = [np.nanmin(best_so_far(speed)), np.nanmin(ch[:, 1])]
    for ax in row:
        ax.set_ylim(bottom=0.95 * min(v for v in lows if np.isfinite(v)))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
fig

# %%
print(
    f"{'problem':8s} {'method':8s} {'best feasible speed (m/s)':>26s} {'rollouts':>9s} {'rollouts to 99 %':>17s}"
)
for name in ("G3", "G19"):
    h = results[name].history
    optax_curve = best_so_far(np.where(h.feasible[:, 0], h.objective[:, 0], -np.inf))
    cma_speed, _, ch = cma_results[name]
    target = 0.99 * max(results[name].objective, cma_speed)
    for method, curve, rollouts in [
        ("optax", optax_curve, np.arange(1, len(optax_curve) + 1)),
        ("CMA-ES", ch[:, 1], np.cumsum(ch[:, 0])),
    ]:
        reached = np.flatnonzero(curve >= target)
        to_target = f"{int(rollouts[reached[0]])}" if reached.size else "not reached"
        print(
            f"{name:8s} {method:8s} {np.nanmax(curve):26.4f} {int(rollouts[-1]):9d} {to_target:>17s}"
        )

# %% [markdown]
# Read the table with the figure: a gradient step needs one rollout and its reverse
# pass, whatever the number of parameters, while CMA-ES must sample a population whose
# size grows with the dimension and learn a covariance matrix from it. With three
# parameters a CMA-ES generation is cheap (a batched forward solve, no reverse pass) and
# it is competitive in wall-clock time; with nineteen it needs many more rollouts to
# approach the gradient's result.
#
# ## The optimised gaits
#
# The joint amplitudes and phases of the G19 optimum against those of the G3 optimum
# (lateral undulation: one amplitude, phases in steps of $\delta$), and the mean power
# along both optimisations.

# %%
g19 = results["G19"].gait
n = g19.amplitudes.shape[0]
joints = np.arange(1, n + 1)
fig = jsplot.new_figure(figsize=(12, 3.8))
ax_a, ax_p, ax_g = fig.subplots(1, 3)
ax_a.plot(joints, np.degrees(np.asarray(g19.amplitudes)), "o-", label="G19")
ax_a.plot(joints, np.degrees(np.full(n, float(g3.amplitude))), "s--", label="G3")
ax_a.set(xlabel="joint i (tail → head)", ylabel="amplitude (deg)", title="Joint amplitudes")
phases = np.unwrap(np.asarray(g19.phases))
ax_p.plot(joints, np.degrees(phases - phases[0]), "o-", label="G19")
ax_p.plot(joints, np.degrees(float(g3.phase_shift) * (joints - 1)), "s--", label="G3")
ax_p.set(
    xlabel="joint i (tail → head)", ylabel="phase relative to joint 1 (deg)", title="Joint phases"
)
for name in ("G3", "G19"):
    ax_g.plot(results[name].history.constraints[:, 0, 0] + 1.0, label=name)
ax_g.axhline(1.0, color="k", ls=":", label="limit")
ax_g.set(xlabel="step", ylabel="mean absolute power (W)", title="Power along the optimisation")
for ax in (ax_a, ax_p, ax_g):
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
print(
    f"G19 optimum: angular frequency {float(g19.angular_frequency):.3f} rad/s; speed "
    f"{results['G19'].objective:.4f} m/s against {results['G3'].objective:.4f} m/s for G3"
)
fig

# %% [markdown]
# ## The best gait, animated
#
# A rollout of the best gait `optimise_gait` found, over the 20 s of the problem, from
# rest; the view follows the robot, and the grid spacing is printed in the frame.

# %%
best_name = max(
    results, key=lambda name: results[name].objective if results[name].feasible else -np.inf
)
robot, _, controller, objective, constraints, _ = problems[best_name]
rollout = js.simulate(
    robot, results[best_name].gait, controller, 20.0, ts=jnp.linspace(0.0, 20.0, FRAMES + 1)
)
with tempfile.TemporaryDirectory() as folder:
    path = os.path.join(folder, "best_gait.gif")
    frames = jsplot.animate(
        rollout, path, fps=8, max_frames=FRAMES + 1, dpi=50, view="follow", figsize=(5.6, 3.4)
    )
    with open(path, "rb") as file:
        gif = file.read()
print(
    f"{best_name}: {frames} frames, {len(gif) / 1e3:.0f} kB; "
    f"average speed over [10, 20] s {float(rollout.average_speed(10.0, 20.0)):.4f} m/s, "
    f"mean power {float(rollout.mean_power(10.0, 20.0)):.3f} W"
)
Image(data=gif, format="gif")

# %% [markdown]
# ## On real ground: exact Coulomb friction (G3C)
#
# `benchmark_problem("G3C")` is G3 on the book's exact Coulomb ground,
# `CoulombFriction(mu_t=0.1, mu_n=1.0)` of (2.17)–(2.19), which `MoreauTimeStepping`
# integrates with stick and slip resolved in every 1 ms step. Sliding alone dissipates
# several watts there, so the limit is 5 W, on the mean *net* actuator power
# $\frac1{10}\int_{10}^{20}\sum_i u_i\dot\phi_i\,dt$: over a steady gait, the power the
# ground dissipates. (The absolute power is no usable constraint on this ground: each
# link's lateral slip, about 0.1 mm/s, decides the sign of its friction force, so the
# joint torques change by O(1) with slips the motion does not feel; see
# `MeanPowerLimit`.)
#
# Adam under the augmented Lagrangian overshoots the power boundary here and needs about
# 150 rollouts; `method="slsqp"` (SciPy's sequential quadratic programming, which takes
# the constraint and the bounds as they are and learns a quasi-Newton model of how the
# speed and the power trade) gets there in a few tens. Below, its path is drawn on the
# map of speed over amplitude and frequency, at the phase shift it ends at, with the
# 5 W boundary.

# %%
robot_c, gait_c, controller_c, objective_c, constraints_c, bounds_c = js.benchmark_problem("G3C")
(power_c,) = constraints_c
start = time.perf_counter()
result_c = js.optimise_gait(
    robot_c,
    gait_c,
    controller_c,
    objective_c,
    constraints=constraints_c,
    bounds=bounds_c,
    steps=SQP_STEPS,
    method="slsqp",
)
best_c = result_c.gait
print(
    f"G3C by SLSQP: {result_c.history.steps} rollouts in {time.perf_counter() - start:.1f} s "
    f"(with compilation); best speed {result_c.objective:.4f} m/s at net power "
    f"{result_c.constraints[0] + float(power_c.max_power):.3f} W, feasible "
    f"{bool(result_c.feasible)}: amplitude {float(best_c.amplitude):.3f} rad, angular "
    f"frequency {float(best_c.angular_frequency):.3f} rad/s, phase shift "
    f"{float(best_c.phase_shift):.3f} rad"
)

# %%
amplitudes = np.linspace(0.05, 0.6, MAP)
frequencies = np.linspace(0.5, 4.0, MAP)
A, W = (a.ravel() for a in np.meshgrid(amplitudes, frequencies, indexing="ij"))
delta = float(best_c.phase_shift)
grid_gaits = js.LateralUndulation(A, W, np.full_like(A, delta), np.zeros_like(A))
start = time.perf_counter()
swept = js.sweep(robot_c, grid_gaits, controller_c, 20.0, ts=jnp.asarray(objective_c.times))
speed_map = np.asarray(jax.vmap(objective_c)(swept)).reshape(MAP, MAP)
power_map = np.asarray(jax.vmap(power_c.value)(swept)).reshape(MAP, MAP)
print(f"{MAP * MAP} rollouts on exact Coulomb ground in {time.perf_counter() - start:.1f} s")

fig = jsplot.new_figure(figsize=(7.5, 5.2))
ax = fig.subplots()
mesh = ax.pcolormesh(frequencies, amplitudes, speed_map, shading="auto", cmap="viridis")
fig.colorbar(mesh, ax=ax, label="average speed over [10, 20] s (m/s)")
if MAP > 2:
    lines = ax.contour(
        frequencies, amplitudes, power_map, levels=[float(power_c.max_power)], colors="w"
    )
    ax.clabel(lines, fmt="%g W")
path = result_c.history.gaits
ax.plot(
    np.asarray(path.angular_frequency)[:, 0],
    np.asarray(path.amplitude)[:, 0],
    "o-",
    color="tab:red",
    ms=3,
    lw=1,
    label="SLSQP's rollouts",
)
ax.plot(
    float(best_c.angular_frequency),
    float(best_c.amplitude),
    "*",
    color="w",
    ms=14,
    label="best feasible",
)
ax.set(
    xlabel="angular frequency ω (rad/s)",
    ylabel="amplitude α (rad)",
    title=f"G3C: speed at phase shift δ = {delta:.2f} rad, and the 5 W net-power boundary",
    ylim=(amplitudes[0], amplitudes[-1]),
)
ax.legend(fontsize=8, loc="upper right")
fig

# %% [markdown]
# The path leaves the map's plane where it changes the phase shift too, so its early
# points lie on other slices. On this ground the best gaits found have a third of the
# viscous optimum's amplitude (0.16–0.18 rad against 0.47 rad) at a higher frequency
# (2.2–2.9 rad/s against 1.66 rad/s): along the 5 W boundary the speed is nearly flat,
# SLSQP's point and a fine grid's best differing by 1 %. `benchmarks/coulomb_tuning.py`
# compares SLSQP and Adam with that grid over all three parameters.
