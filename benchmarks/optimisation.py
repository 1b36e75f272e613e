r"""Gait optimisation: gradients through the rollout (optax Adam) against CMA-ES.

The problems are `jaxsnake.benchmark_problem("G3")` and `("G19")`: a ten-link
robot on viscous ground (c_t = 1, c_n = 10) under `LinearisingPD(kp=20, kd=5)`, from rest;
maximise the average speed v = |p(20) - p(10)| / 10 subject to a mean absolute actuator
power over [10, 20] s of at most 1 W. G3 optimises lateral undulation (amplitude, angular
frequency, phase shift: 3 parameters), G19 a joint gait (an amplitude and a phase per joint
and one angular frequency: 19 parameters), both within the bounds of `benchmark_problem`.

Methods, all on the same simulator (jaxsnake's batch engine through public calls: a batch
is one `jaxsnake.simulate` with `chunk_size` equal to the batch, its rollouts integrated as
one system; Tsit5, rtol 1e-6, atol 1e-8, float64):

- ``adam-1``, ``adam-K``: `jaxsnake.optimise_gait` (Adam with a cosine-decayed learning
  rate, augmented Lagrangian for the power limit, bounds by a logistic reparameterisation)
  from the problem's initial gait, and from K starts drawn inside the bounds, optimised
  together. A gradient evaluation (one forward and one backward pass through the rollout)
  counts as one rollout; they are also reported apart.
- ``cma-s``: CMA-ES (the `cma` package) with seed s, on the bounded parameters scaled to
  [0, 1] (bounds handled by `cma`'s `BoundTransform`) and the free phases in units of
  pi rad, initial step 0.25, from the same initial gait, its default population, each
  generation evaluated as one batch. The power limit enters as an exact l1 penalty,
  minimise -v + mu max(0, P / P_max - 1) with mu = 1 m/s, which exceeds the limit's
  Lagrange multiplier (about 0.1 m/s per unit of relative violation) several times, so the
  penalised minimiser is the constrained one; only feasible evaluations count as found.
  A generation in which a rollout fails (the batched `simulate` raises) is evaluated again
  by `jaxsnake.sweep`, which flags the failed rollouts; they count as infeasible.

For each problem the best known value is the best feasible speed of all runs, and for G19
and G19C also that of the best gait of G3 or G3C (run first) as their `JointGait`
(`JointGait.from_lateral_undulation`: the same motion), re-simulated there: a lateral
undulation is a joint gait, so the larger family holds the smaller one's optimum. Each run
reports its best feasible speed, and the rollouts and wall time it needed to come within
1 % of the best known value. Compilation is done before the timed runs (and reported
apart); the best gait of each run is re-simulated with `jaxsnake.simulate` to confirm its
speed and power. The machine is shared: wall times are noisy.

**Random starts (G19).** From `random_starts` starts (8 in the full run) drawn uniformly in
the problem's bounds with a fixed seed (`RANDOM_SEED`; the amplitudes and the angular
frequency, the bounded leaves; the free phases keep the initial gait's values, as
`optimise_gait` draws its own starts), each method runs once from each start with the
budget of the comparison above (Adam `adam_steps` gradient evaluations, CMA-ES
`cma_generations` generations with its mean at the start and step 0.25). Per start and
method: the wall time and rollouts until the best feasible speed so far is within 1 % of
the best known value (or not reached within the budget), the final iterate's speed, and
whether the iterates settle. The iterates are Adam's parameters at each gradient
evaluation and CMA-ES's distribution mean after each generation (the means of the last
generations are evaluated after the run, outside its timing); they *settle* when, over the
last `SETTLE_FRACTION` (10 %) of the iterations, their speeds span (max - min) less than
`SETTLE_TOLERANCE` (0.1 %) of the final iterate's speed.

**Exact Coulomb ground (``--problems coulomb``).** G3C and G19C (`benchmark_problem`) pose
the same problems on `CoulombFriction(0.1, 1.0)`, integrated by `MoreauTimeStepping` at
its 1 ms step, with the mean *net* actuator power at most 5 W. There the gradient
methods (SLSQP's Jacobians by `optimise_gait`'s default: forward mode for G3C's three
free variables, reverse mode for G19C's nineteen) are

- ``slsqp``: `optimise_gait(..., method="slsqp")` on the exact ground from the initial
  gait;
- ``slsqp-banded``, a homotopy: SLSQP first on banded ground (the same scheme with a
  1 mm/s stick band, `MoreauTimeStepping(stick_velocity=BAND)`, on which speed and power
  are smooth functions of the gait), then SLSQP on the exact ground from the banded run's
  best gait. The banded stage aims `BAND_INSIDE` (0.5 %) inside the power limit, so that
  its optimum is feasible on the exact ground as well. Only the exact ground's evaluations
  count as found; the banded stage's time counts in full.

Both run from the random starts too, and on G19C a third:

- ``slsqp-lifted``, coarse to fine: the homotopy on G3C's lateral family from the lateral
  undulation nearest the start (its mean amplitude, the least-squares step of its phases,
  its frequency), then SLSQP on all nineteen parameters from the lifted best gait. The
  first stage's evaluations are G19C's too (a lateral undulation and its joint gait are
  one rollout), so they count as found. Beside it, as its gradient-free counterpart,
  ``cma-lifted``: CMA-ES on the lateral family from the same lateral undulation, with
  G3C's budget.

The grid reference of G3C is `benchmarks/coulomb_tuning.py`.

**Servos (``--problems servo``).** G3R is G3C with the linearising controller replaced by
`TorquePD(50, 5, max_torque=3)`: the step over all N + 2 velocities at 0.5 ms. Its
gradient methods take forward-mode Jacobians (three tangents); from its 8 random starts
the homotopy alone runs beside CMA-ES (plain SLSQP stops at a kink of the exact ground
from the initial gait).

Writes `benchmarks/results/optimisation.{json,md,png}` (``--quick``: ``optimisation-quick.*``;
``--problems coulomb``: ``optimisation-coulomb*``; ``--problems servo``:
``optimisation-servo*``), atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    machine_info,
    markdown_table,
)
from jaxsnake import benchmark_problem, optimise_gait  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
PENALTY = 1.0  # m/s per unit of relative power violation, for CMA-ES
TOL = dict(rtol=1e-6, atol=1e-8)
CMA_SIGMA = 0.25  # CMA-ES's initial step, in the coordinates of `Coding`
RANDOM_SEED = 20190619  # the random starts' draws
SETTLE_FRACTION = 0.1  # the iterates settle when, over this last fraction of iterations,
SETTLE_TOLERANCE = 1e-3  # their speeds span less than this fraction of the final one

# `random_starts`: the random-start comparison, with the same `adam_steps` and
# `cma_generations` per start as the runs above it.
# On exact Coulomb ground (G3C, G19C) the gradient method is SLSQP (`slsqp_steps`
# rollouts), which needs far fewer rollouts there than Adam (`adam_steps` None: no Adam
# run; `benchmarks/coulomb_tuning.py` compares the two on G3C); `starts` None skips the
# multi-start Adam run.
FULL = {
    "G3": dict(adam_steps=150, starts=4, cma_generations=100, cma_seeds=(1, 2), random_starts=0),
    "G19": dict(adam_steps=200, starts=3, cma_generations=220, cma_seeds=(1, 2), random_starts=8),
    "G3C": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=40,
        banded_steps=(25, 15),
        cma_generations=100,
        cma_seeds=(1,),
        random_starts=8,
    ),
    "G19C": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=80,
        banded_steps=(50, 30),
        lifted_steps=(25, 15, 20),
        lifted_cma_generations=100,
        cma_generations=220,
        cma_seeds=(1,),
        random_starts=8,
    ),
    # G3R's rollouts are ~25x G3C's (0.5 ms steps over N + 2 unknowns): forward-mode
    # Jacobians (3 tangents); from 8 random starts the homotopy alone (plain SLSQP stops at
    # the exact ground's kinks, measured from the initial gait) against CMA-ES.
    "G3R": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=40,
        banded_steps=(25, 15),
        forward=True,
        cma_generations=100,
        cma_seeds=(1,),
        random_starts=8,
        random_slsqp=False,
    ),
}
QUICK = {
    "G3": dict(adam_steps=8, starts=2, cma_generations=4, cma_seeds=(1,), random_starts=0),
    "G19": dict(adam_steps=8, starts=2, cma_generations=4, cma_seeds=(1,), random_starts=2),
    "G3C": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=3,
        banded_steps=(3, 2),
        cma_generations=2,
        cma_seeds=(1,),
        random_starts=1,
    ),
    "G19C": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=3,
        banded_steps=(3, 2),
        lifted_steps=(3, 2, 2),
        lifted_cma_generations=2,
        cma_generations=2,
        cma_seeds=(1,),
        random_starts=2,
    ),
    "G3R": dict(
        adam_steps=None,
        starts=None,
        slsqp_steps=2,
        banded_steps=(2, 2),
        forward=True,
        cma_generations=1,
        cma_seeds=(1,),
        random_starts=1,
        random_slsqp=False,
    ),
}
PROBLEM_SETS = {"viscous": ("G3", "G19"), "coulomb": ("G3C", "G19C"), "servo": ("G3R",)}
TITLES = {
    "viscous": "",
    "coulomb": " on exact Coulomb ground",
    "servo": " of torque-limited servos on exact Coulomb ground",
}
# The banded ground of the homotopy: exact Coulomb friction with a 1 mm/s stick band
# (`MoreauTimeStepping(stick_velocity=...)`), on which speed and power are smooth functions
# of the gait (`coulomb-power.md`).
BAND = 1e-3  # m/s
# The banded stage aims this fraction inside the power limit, so that its optimum is
# feasible on the exact ground too: the band changes the net power at a given gait by
# about 0.1 % (measured at G19C's banded optimum: 4.9985 W banded, 5.0037 W exact).
BAND_INSIDE = 0.005
# Problems whose gait family holds another's: the `JointGait` of
# `JointGait.from_lateral_undulation` is the lateral undulation itself, on the same robot,
# controller, objective and limit. The larger problem's best known value counts the
# smaller one's best gait, lifted and re-simulated there; its coarse-to-fine method
# ("slsqp-lifted") starts on the smaller family.
LATERAL_FAMILY = {"G19": "G3", "G19C": "G3C"}


def solver_for(name):
    """Tsit5 on viscous ground; the default (`MoreauTimeStepping`) on exact Coulomb ground
    (G3C, G19C, G3R)."""
    return diffrax.Tsit5() if name in ("G3", "G19") else None


def gait_leaf_names(gait) -> tuple[str, ...]:
    """The names of a gait's leaves as `benchmark_problem`'s bounds key them (its fields)."""
    flat, _ = jax.tree_util.tree_flatten_with_path(gait)
    return tuple(jax.tree_util.keystr(path).lstrip(".") for path, _ in flat)


# ----------------------------------------------------------------------------------------
# The parameter vector of CMA-ES
# ----------------------------------------------------------------------------------------


class Coding:
    """Gait <-> CMA-ES coordinates: bounded leaves scaled to [0, 1], free ones in pi rad."""

    def __init__(self, gait, bounds):
        self.gait = gait
        self.names = gait_leaf_names(gait)
        self.leaves, self.treedef = jax.tree_util.tree_flatten(gait)
        self.entries = []  # (leaf index, element index or None, lo, hi) per coordinate
        for i, (name, leaf) in enumerate(zip(self.names, self.leaves, strict=True)):
            bound = bounds.get(name, "free")
            if bound is None:
                continue
            elements = [None] if np.ndim(leaf) == 0 else list(range(np.size(leaf)))
            for e in elements:
                lo, hi = (None, None) if bound == "free" else bound
                self.entries.append((i, e, lo, hi))

    @property
    def size(self) -> int:
        return len(self.entries)

    def bounds(self):
        lower = [0.0 if lo is not None else None for _, _, lo, _ in self.entries]
        upper = [1.0 if lo is not None else None for _, _, lo, _ in self.entries]
        return [lower, upper]

    def encode(self, gait) -> np.ndarray:
        leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(gait)]
        out = []
        for i, e, lo, hi in self.entries:
            v = float(leaves[i] if e is None else leaves[i][e])
            out.append((v - lo) / (hi - lo) if lo is not None else v / np.pi)
        return np.asarray(out)

    def decode(self, X: np.ndarray):
        """A batched gait (leaves leading with the rows of X)."""
        X = np.atleast_2d(X)
        leaves = [
            np.broadcast_to(np.asarray(a), (X.shape[0],) + np.shape(a)).copy() for a in self.leaves
        ]
        for j, (i, e, lo, hi) in enumerate(self.entries):
            v = lo + (hi - lo) * np.clip(X[:, j], 0.0, 1.0) if lo is not None else np.pi * X[:, j]
            if e is None:
                leaves[i] = v
            else:
                leaves[i][:, e] = v
        return jax.tree_util.tree_unflatten(self.treedef, [jnp.asarray(a) for a in leaves])


@eqx.filter_jit
def _evaluate_together(gaits, robot, controller, objective, constraint, t1, ts, solver):
    """Speed and power constraint g of a batch of gaits, integrated as one system."""
    batch = jax.tree_util.tree_leaves(gaits)[0].shape[0]
    trajectory = jaxsnake.simulate(
        robot, gaits, controller, t1, ts=ts, solver=solver, chunk_size=batch, **TOL
    )
    f = eqx.filter_vmap(lambda tr: objective(tr))(trajectory)
    g = eqx.filter_vmap(lambda tr: constraint(tr))(trajectory)
    return f, g


def evaluate(gaits, robot, controller, objective, constraint, ts, solver):
    """Speed, power constraint g and success of each of a batch of gaits (NumPy arrays).

    The batch is one system of the batched `jaxsnake.simulate`, which raises if any rollout
    fails; the batch is then integrated again by `jaxsnake.sweep` (in one chunk), which
    flags the rollouts that fail on their own, so that one bad candidate costs CMA-ES that
    candidate rather than the run.
    """
    t1 = float(ts[-1])
    try:
        f, g = _evaluate_together(gaits, robot, controller, objective, constraint, t1, ts, solver)
        f, g = np.asarray(f), np.asarray(g)
        return f, g, np.ones(f.shape, bool)
    except eqx.EquinoxRuntimeError:
        batch = jax.tree_util.tree_leaves(gaits)[0].shape[0]
        trajectory = jaxsnake.sweep(
            robot, gaits, controller, t1, ts=ts, solver=solver, chunk_size=batch, **TOL
        )
        f = np.asarray(eqx.filter_vmap(lambda tr: objective(tr))(trajectory))
        g = np.asarray(eqx.filter_vmap(lambda tr: constraint(tr))(trajectory))
        return f, g, np.asarray(trajectory.success)


# ----------------------------------------------------------------------------------------
# The runs
# ----------------------------------------------------------------------------------------


def gradient_options(name) -> dict:
    """The tolerances, and the adjoint: forward-mode Jacobians where the problem's settings
    ask, else `optimise_gait`'s default (reverse mode, but forward mode for SLSQP with at
    most eight free variables: G3C's three)."""
    forward = FULL[name].get("forward", False)
    return dict(TOL, adjoint=diffrax.ForwardMode()) if forward else dict(TOL)


def run_gradient(name, starts, steps, seed=0, gait=None, method="adam"):
    """`optimise_gait` with K = `starts` from the problem's initial gait, or from `gait`
    (`method="slsqp"`: SLSQP, one start)."""
    robot, gait0, controller, objective, constraints, bounds = benchmark_problem(name)
    gait = gait0 if gait is None else gait
    kwargs = dict(
        constraints=constraints,
        bounds=bounds,
        starts=starts,
        method=method,
        solver=solver_for(name),
        **gradient_options(name),
    )
    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    optimise_gait(robot, gait, controller, objective, steps=2, key=key, **kwargs)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = optimise_gait(robot, gait, controller, objective, steps=steps, key=key, **kwargs)
    total = time.perf_counter() - t0
    h = result.history
    feasible_best = np.where(h.feasible, h.objective, -np.inf).max(axis=1)
    run = {
        "method": method if starts == 1 else f"{method}-{starts}",
        "kind": "gradient",
        "starts": starts,
        # SLSQP may end before its budget: the rows it took
        "steps": h.steps,
        "rollouts": (np.arange(1, h.steps + 1) * starts).tolist(),
        "best_so_far": np.maximum.accumulate(feasible_best).tolist(),
        "wall_s": h.wall_time.tolist(),
        "total_wall_s": total,
        "warmup_s": compile_s,
        "gradient_evaluations": h.steps * starts,
        "best_gait": result.gait if result.feasible else None,
        "best": result.objective if result.feasible else None,
    }
    if starts == 1:
        # The iterate at each gradient evaluation: its speed and whether it was feasible.
        run["iterate_objective"] = h.objective[:, 0].tolist()
        run["iterate_feasible"] = h.feasible[:, 0].tolist()
    return run


def run_banded(name, steps, gait=None):
    """The homotopy: SLSQP on banded ground (`BAND`), with the power limit `BAND_INSIDE`
    lower, for `steps[0]` evaluations from the problem's initial gait or `gait`; then SLSQP
    on the exact ground and the true limit for `steps[1]` from the banded run's best
    feasible gait, its first evaluation that gait on the exact ground. Only the exact
    ground's evaluations count as found: the banded run's rows are in the timing but not
    in the best so far."""
    robot, gait0, controller, objective, constraints, bounds = benchmark_problem(name)
    gait = gait0 if gait is None else gait
    (power,) = constraints
    inside = jaxsnake.MeanPowerLimit(
        float(power.max_power) * (1 - BAND_INSIDE), power.t_start, power.t_end, absolute=False
    )
    kwargs = dict(constraints=constraints, bounds=bounds, method="slsqp", **gradient_options(name))
    banded = dict(
        kwargs, constraints=(inside,), solver=jaxsnake.MoreauTimeStepping(stick_velocity=BAND)
    )
    t0 = time.perf_counter()
    optimise_gait(robot, gait, controller, objective, steps=2, **banded)
    optimise_gait(robot, gait, controller, objective, steps=2, **kwargs)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    first = optimise_gait(robot, gait, controller, objective, steps=steps[0], **banded)
    t_first = time.perf_counter() - t0
    second = optimise_gait(robot, first.gait, controller, objective, steps=steps[1], **kwargs)
    total = time.perf_counter() - t0
    h1, h2 = first.history, second.history
    exact = np.where(h2.feasible[:, 0], h2.objective[:, 0], -np.inf)
    best_so_far = np.concatenate([np.full(h1.steps, -np.inf), np.maximum.accumulate(exact)])
    return {
        "method": "slsqp-banded",
        "kind": "gradient-banded",
        "starts": 1,
        "steps": h1.steps + h2.steps,
        "banded_steps": h1.steps,
        "rollouts": np.arange(1, h1.steps + h2.steps + 1).tolist(),
        "best_so_far": best_so_far.tolist(),
        "wall_s": np.concatenate([h1.wall_time, t_first + h2.wall_time]).tolist(),
        "total_wall_s": total,
        "warmup_s": compile_s,
        "gradient_evaluations": h1.steps + h2.steps,
        "best_gait": second.gait if second.feasible else None,
        "best": second.objective if second.feasible else None,
        "banded_best": first.objective if first.feasible else None,
        # The exact ground's iterates (the polish), for the settling test.
        "iterate_objective": h2.objective[:, 0].tolist(),
        "iterate_feasible": h2.feasible[:, 0].tolist(),
    }


def lateral_projection(family, gait):
    """The lateral undulation of problem `family` nearest a `JointGait`: the mean amplitude,
    the least-squares phase step of its unwrapped phases (through the first joint's) and
    its angular frequency, each clipped to `family`'s bounds, with `family`'s own offset
    (fixed in G3 and G3C)."""
    _, lateral0, _, _, _, bounds = benchmark_problem(family)
    phases = np.unwrap(np.asarray(gait.phases, float))
    i = np.arange(phases.size)
    step = float(i @ (phases - phases[0]) / (i @ i))

    def clip(key, value):
        bound = bounds.get(key)
        return float(np.clip(value, *bound)) if isinstance(bound, tuple) else float(value)

    return jaxsnake.LateralUndulation(
        jnp.asarray(clip("amplitude", np.mean(gait.amplitudes))),
        jnp.asarray(clip("angular_frequency", gait.angular_frequency)),
        jnp.asarray(clip("phase_shift", step)),
        jnp.asarray(float(lateral0.offset)),
    )


def lift(name, lateral):
    """A lateral undulation as the `JointGait` of problem `name` (the same motion)."""
    robot = benchmark_problem(name)[0]
    return jaxsnake.JointGait.from_lateral_undulation(lateral, robot.n_links - 1)


def run_lifted(name, steps, gait=None):
    """Coarse to fine: the homotopy of `run_banded` (`steps[0]` banded, `steps[1]` exact
    evaluations) on the lateral family `LATERAL_FAMILY[name]`, from the lateral undulation
    nearest the start (`lateral_projection`), then SLSQP on all of problem `name`'s
    parameters for `steps[2]` evaluations from the lifted best gait. A lateral undulation's
    speed and power are those of its lifted `JointGait` (the same rollout), so the first
    stage's exact-ground evaluations count as found, as the homotopy's do."""
    family = LATERAL_FAMILY[name]
    gait = benchmark_problem(name)[1] if gait is None else gait
    # Each stage compiles before its own clock starts (`run_banded`, `run_gradient`).
    coarse = run_banded(family, steps[:2], gait=lateral_projection(family, gait))
    # With no feasible lateral gait, the refinement starts from the start itself.
    refine_from = gait if coarse["best_gait"] is None else lift(name, coarse["best_gait"])
    fine = run_gradient(name, 1, steps[2], gait=refine_from, method="slsqp")
    wall = np.concatenate([coarse["wall_s"], coarse["total_wall_s"] + np.asarray(fine["wall_s"])])
    best_so_far = np.maximum.accumulate(
        np.concatenate([coarse["best_so_far"], np.asarray(fine["best_so_far"], float)])
    )
    n = coarse["steps"] + fine["steps"]
    coarse_best = -np.inf if coarse["best"] is None else coarse["best"]
    fine_best = -np.inf if fine["best"] is None else fine["best"]
    if fine_best >= coarse_best and fine["best_gait"] is not None:
        best, best_gait = fine["best"], fine["best_gait"]
    elif coarse["best_gait"] is not None:
        best, best_gait = coarse["best"], lift(name, coarse["best_gait"])
    else:
        best, best_gait = None, None
    return {
        "method": "slsqp-lifted",
        "kind": "gradient-lifted",
        "starts": 1,
        "steps": n,
        "banded_steps": coarse["banded_steps"],
        "coarse_steps": coarse["steps"],
        "rollouts": np.arange(1, n + 1).tolist(),
        "best_so_far": best_so_far.tolist(),
        "wall_s": wall.tolist(),
        "total_wall_s": float(wall[-1]),
        "warmup_s": coarse["warmup_s"] + fine["warmup_s"],
        "gradient_evaluations": n,
        "best_gait": best_gait,
        "best": best,
        "coarse_best": coarse["best"],
        # All of the problem's parameters: the refinement's iterates, for the settling test.
        "iterate_objective": fine["iterate_objective"],
        "iterate_feasible": fine["iterate_feasible"],
    }


def run_cma(name, generations, seed, start=None):
    """CMA-ES from the problem's initial gait, or with its mean at the gait `start`."""
    import cma

    robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
    (power,) = constraints
    coding = Coding(gait, bounds)
    mean0 = coding.encode(gait if start is None else start)
    ts = jnp.asarray(sorted(set(objective.times) | set(power.times)))
    options = {"bounds": coding.bounds(), "seed": seed, "verbose": -9}
    es = cma.CMAEvolutionStrategy(mean0, CMA_SIGMA, options)
    args = (robot, controller, objective, power, ts, solver_for(name))
    t0 = time.perf_counter()
    evaluate(coding.decode(np.tile(mean0, (es.popsize, 1))), *args)
    compile_s = time.perf_counter() - t0
    rollouts, best_so_far, wall, means = [], [], [], []
    best, best_x = -np.inf, None
    count = 0
    t0 = time.perf_counter()
    for _ in range(generations):
        X = np.asarray(es.ask())
        f, g, ok = evaluate(coding.decode(X), *args)
        f = np.where(ok, f, -np.inf)
        relative = np.where(ok, g / float(power.max_power), np.inf)
        feasible = ok & (g <= 0)
        for k in np.flatnonzero(feasible & (f > best)):
            best, best_x = float(f[k]), X[k].copy()
        penalised = -f + PENALTY * np.maximum(relative, 0.0)
        es.tell(list(X), [float(v) if np.isfinite(v) else 1e3 for v in penalised])
        means.append(np.asarray(es.result.xfavorite))  # the mean, within the bounds
        count += len(X)
        rollouts.append(count)
        best_so_far.append(best)
        wall.append(time.perf_counter() - t0)
    total = time.perf_counter() - t0
    best_gait = None
    if best_x is not None:
        best_gait = jax.tree_util.tree_map(lambda a: a[0], coding.decode(best_x))
    # The means of the last generations, evaluated now (outside the timing), in batches of
    # the population's size so that the compiled evaluation is reused.
    tail = settle_window(generations)
    M = np.asarray(means[-tail:])
    pad = -len(M) % es.popsize
    f, g, ok = evaluate(coding.decode(np.concatenate([M, np.repeat(M[-1:], pad, 0)])), *args)
    f, g, ok = f[: len(M)], g[: len(M)], ok[: len(M)]
    return {
        "method": f"cma-{seed}",
        "kind": "cma-es",
        "popsize": es.popsize,
        "generations": generations,
        "rollouts": rollouts,
        "best_so_far": best_so_far,
        "wall_s": wall,
        "total_wall_s": total,
        "warmup_s": compile_s,
        "gradient_evaluations": 0,
        "best_gait": best_gait,
        "best": best if np.isfinite(best) else None,
        # The distribution mean's speed over the last generations (None where it failed).
        "iterate_objective_tail": [float(v) if k else None for v, k in zip(f, ok, strict=True)],
        "iterate_feasible_tail": (ok & (g <= 0)).tolist(),
        "final_sigma": float(es.sigma),
    }


def run_cma_lifted(name, generations, seed, start=None):
    """The coarse stage's counterpart for CMA-ES: CMA-ES on the lateral family
    `LATERAL_FAMILY[name]` (its mean at the lateral undulation nearest the start, its step
    `CMA_SIGMA`), for `generations` generations. Its rollouts are problem `name`'s too (a
    lateral undulation and its joint gait are one rollout), its best gait lifted."""
    family = LATERAL_FAMILY[name]
    gait = benchmark_problem(name)[1] if start is None else start
    run = run_cma(family, generations, seed, start=lateral_projection(family, gait))
    if run["best_gait"] is not None:
        run["best_gait"] = lift(name, run["best_gait"])
    return dict(run, method=f"cma-lifted-{seed}", kind="cma-lifted")


def settle_window(iterations: int) -> int:
    """The last iterations over which settling is judged: `SETTLE_FRACTION` of them, >= 2."""
    return min(iterations, max(2, int(np.ceil(SETTLE_FRACTION * iterations))))


def settling(run) -> dict:
    """The final iterate's speed and feasibility, and whether the iterates settle: over the
    last `settle_window` iterations their speeds span (max - min) less than
    `SETTLE_TOLERANCE` of the final one (a failed iterate in the window: not settled)."""
    if "iterate_objective" in run:
        n = settle_window(len(run["iterate_objective"]))
        values = run["iterate_objective"][-n:]
        final_feasible = bool(run["iterate_feasible"][-1])
    else:
        values = run["iterate_objective_tail"]
        final_feasible = bool(run["iterate_feasible_tail"][-1])
    values = np.asarray([np.nan if v is None else v for v in values], float)
    final = float(values[-1])
    spread = (
        float((values.max() - values.min()) / abs(final)) if np.all(np.isfinite(values)) else None
    )
    return {
        "final_objective": final if np.isfinite(final) else None,
        "final_feasible": final_feasible,
        "settle_iterations": len(values),
        "settle_spread": spread,
        "settled": spread is not None and spread < SETTLE_TOLERANCE,
    }


def draw_random_starts(name, count, seed=RANDOM_SEED):
    """`count` gaits of problem `name` with every bounded leaf drawn uniformly in its bounds
    (fixed seed); free leaves keep the initial gait's values, frozen ones too."""
    _, gait, _, _, _, bounds = benchmark_problem(name)
    rng = np.random.default_rng(seed)
    leaves, treedef = jax.tree_util.tree_flatten(gait)
    names = gait_leaf_names(gait)
    starts = []
    for _ in range(count):
        drawn = []
        for leaf_name, leaf in zip(names, leaves, strict=True):
            bound = bounds.get(leaf_name, "free")
            if isinstance(bound, tuple):
                lo, hi = bound
                drawn.append(
                    jnp.asarray(rng.uniform(lo, hi, np.shape(leaf)), jnp.result_type(leaf))
                )
            else:
                drawn.append(leaf)
        starts.append(jax.tree_util.tree_unflatten(treedef, drawn))
    return starts


def run_random_starts(name, settings):
    """The gradient methods (Adam, or SLSQP unless `random_slsqp` is False, and the banded
    homotopy where `banded_steps` is set) and CMA-ES from each of
    `settings["random_starts"]` random starts, with the budgets per start of the comparison
    from the initial gait. CMA-ES from start k uses seed k + 1 (seed 0 would make `cma`
    draw its own)."""
    runs = []
    for k, start in enumerate(draw_random_starts(name, settings["random_starts"])):
        gradient = []
        if "slsqp_steps" in settings and settings.get("random_slsqp", True):
            gradient.append(
                run_gradient(name, 1, settings["slsqp_steps"], gait=start, method="slsqp")
            )
        elif "slsqp_steps" not in settings:
            gradient.append(run_gradient(name, 1, settings["adam_steps"], gait=start))
        if "banded_steps" in settings:
            gradient.append(run_banded(name, settings["banded_steps"], gait=start))
        if "lifted_steps" in settings:
            gradient.append(run_lifted(name, settings["lifted_steps"], gait=start))
        cma_runs = [run_cma(name, settings["cma_generations"], k + 1, start=start)]
        if "lifted_steps" in settings:
            generations = settings["lifted_cma_generations"]
            cma_runs.append(run_cma_lifted(name, generations, k + 1, start=start))
        for run in (*gradient, *cma_runs):
            run["start"] = k
            run["start_parameters"] = gait_summary(start)
            runs.append(run)
            print(
                f"  start {k} {run['kind']:8s} best {run['best']}  ({run['total_wall_s']:.1f} s)",
                flush=True,
            )
    return runs


def verify(name, gait):
    """Speed and mean power of a gait re-simulated alone with `jaxsnake.simulate`."""
    robot, _, controller, objective, constraints, _ = benchmark_problem(name)
    (power,) = constraints
    ts = jnp.asarray(sorted(set(objective.times) | set(power.times)))
    trajectory = jaxsnake.simulate(
        robot, gait, controller, float(ts[-1]), ts=ts, solver=solver_for(name), **TOL
    )
    return float(objective(trajectory)), float(power.value(trajectory))


def within(run, target):
    """Rollouts and wall time at which a run first reached `target` (None if never)."""
    best = np.asarray(run["best_so_far"], float)
    hit = np.flatnonzero(best >= target)
    if hit.size == 0:
        return None, None
    k = int(hit[0])
    return int(run["rollouts"][k]), float(run["wall_s"][k])


def gait_summary(gait):
    return {
        name: np.asarray(leaf).round(6).tolist()
        for name, leaf in zip(gait_leaf_names(gait), jax.tree_util.tree_leaves(gait), strict=True)
    }


# ----------------------------------------------------------------------------------------
# Reporting
# ----------------------------------------------------------------------------------------


def summarise_random_starts(runs) -> dict:
    """Per method: how many starts reached 1 % and settled, and the median and worst wall
    time and rollouts to 1 % over all starts (a start that never reached it counts as
    infinitely slow, so a median or worst of None means "not reached")."""
    out = {}
    for kind in dict.fromkeys(r["kind"] for r in runs):
        mine = [r for r in runs if r["kind"] == kind]
        wall = [np.inf if r["wall_s_to_1pct"] is None else r["wall_s_to_1pct"] for r in mine]
        count = [np.inf if r["rollouts_to_1pct"] is None else r["rollouts_to_1pct"] for r in mine]
        out[kind] = {
            "starts": len(mine),
            "reached_1pct": sum(r["wall_s_to_1pct"] is not None for r in mine),
            "settled": sum(r["settled"] for r in mine),
            "median_wall_s_to_1pct": float(np.median(wall)),
            "worst_wall_s_to_1pct": float(np.max(wall)),
            "median_rollouts_to_1pct": float(np.median(count)),
            "worst_rollouts_to_1pct": float(np.max(count)),
            "rollouts_per_start": int(mine[0]["rollouts"][-1]),
            "median_total_wall_s": float(np.median([r["total_wall_s"] for r in mine])),
        }
    return out


def best_known_source(data) -> str:
    """Where a problem's best known value comes from, in words."""
    lifted = data.get("lifted_family_best")
    if lifted is None:
        return "the best feasible speed of all runs"
    text = (
        f"the best feasible speed of all runs and of {lifted['from']}'s best gait as this "
        f"problem's `JointGait`, which re-simulates at v = {lifted['speed']:.5f} m/s, "
        f"P = {lifted['power']:.4f} W"
    )
    if not lifted["feasible"]:
        return text + ", over the limit"
    if lifted["speed"] >= data["best_known"]:
        return text + ": the best known is that lifted gait"
    return text


def method_label(run) -> str:
    if run["kind"] == "cma-es":
        return "CMA-ES"
    if run["kind"] == "cma-lifted":
        return "CMA-ES on the lateral family"
    labels = {
        "adam": "Adam",
        "slsqp": "SLSQP",
        "slsqp-banded": "SLSQP banded, then exact",
        "slsqp-lifted": "SLSQP, lateral family then all",
    }
    return labels.get(run["method"], run["method"])


def random_starts_section(name, data, budgets="the budgets per run of the table above") -> str:
    """The Markdown section of the random-start comparison; `budgets` says where the
    budgets per run come from."""
    info = data["random_starts"]
    runs = info["runs"]
    popsize = next(r["popsize"] for r in runs if r["kind"] == "cma-es")
    rows = []
    for run in runs:
        final = run["final_objective"]
        if final is not None:
            final = f"{final:.5f}" + ("" if run["final_feasible"] else " (infeasible)")
        spread = run["settle_spread"]
        settled = ("yes" if run["settled"] else "no") + (
            f" ({spread:.1e})" if spread is not None else " (a failed iterate)"
        )
        rows.append(
            [
                run["start"],
                method_label(run),
                "not reached" if run["wall_s_to_1pct"] is None else run["wall_s_to_1pct"],
                "not reached" if run["rollouts_to_1pct"] is None else run["rollouts_to_1pct"],
                None if run["best"] is None else f"{run['best']:.5f}",
                final,
                settled,
            ]
        )
    table = markdown_table(
        [
            "start",
            "method",
            "time to 1% (s)",
            "rollouts to 1%",
            "best feasible v (m/s)",
            "final objective (m/s)",
            "settled (spread)",
        ],
        rows,
    )

    def seconds(v):
        return "not reached" if not np.isfinite(v) else f"{v:.3g} s"

    def count(v):
        return "not reached" if not np.isfinite(v) else f"{v:.0f}"

    lines = []
    labels = {r["kind"]: method_label(r) for r in runs}
    for kind, summary in info["summary"].items():
        label = labels[kind]
        lines.append(
            f"- {label}: {summary['reached_1pct']} of {summary['starts']} starts reached 1 % "
            f"within {summary['rollouts_per_start']} rollouts; time to 1 % median "
            f"{seconds(summary['median_wall_s_to_1pct'])}, worst "
            f"{seconds(summary['worst_wall_s_to_1pct'])} (rollouts median "
            f"{count(summary['median_rollouts_to_1pct'])}, worst "
            f"{count(summary['worst_rollouts_to_1pct'])}); the iterates settled from "
            f"{summary['settled']} of {summary['starts']} starts; a whole run took "
            f"{summary['median_total_wall_s']:.3g} s (median)."
        )
    window = 100 * info["settle_fraction"]
    return (
        f"## {name} from {info['count']} random starts\n\n"
        f"The starts are drawn uniformly in the problem's bounds (seed {info['seed']}: the "
        "amplitudes and the angular frequency; the free phases keep the initial gait's "
        "values). From each, "
        + (
            f"{labels['gradient']} runs {info['gradient_steps']} gradient evaluations, "
            if "gradient" in labels
            else ""
        )
        + (
            f"the homotopy ({labels['gradient-banded']}) runs {info['banded_steps'][0]} "
            f"evaluations on banded ground and then {info['banded_steps'][1]} on the exact "
            "ground, "
            if "gradient-banded" in labels
            else ""
        )
        + (
            f"the coarse-to-fine method ({labels['gradient-lifted']}) runs that homotopy for "
            f"{info['lifted_steps'][0]} + {info['lifted_steps'][1]} evaluations on the "
            "lateral undulation nearest the start (its mean amplitude, its phase step, its "
            f"frequency), then SLSQP for {info['lifted_steps'][2]} on all the parameters "
            "from the lifted best gait, "
            if "gradient-lifted" in labels
            else ""
        )
        + ("" if "cma-lifted" in labels else "and ")
        + f"CMA-ES {info['cma_generations']} "
        f"generations of {popsize} ({info['cma_generations'] * popsize} rollouts; "
        f"{info['count'] * info['cma_generations'] * popsize} over all starts), its mean at "
        f"the start and its step {info['cma_sigma']}"
        + (
            f", and CMA-ES on the lateral family {info['lifted_cma_generations']} generations "
            "from the same lateral undulation as the coarse-to-fine method"
            if "cma-lifted" in labels
            else ""
        )
        + f": {budgets}. "
        "'to 1%' is measured against the same best known value. The final objective is the "
        "speed of the last iterate (the gradient method's parameters at its last evaluation, "
        "CMA-ES's distribution mean after its last generation). The iterates settle when, "
        f"over the last {window:.0f} % of the iterations, their speeds span less than "
        f"{100 * info['settle_tolerance']:.1f} % of the final one (the spread, max - min over "
        "the final speed, in brackets). The runs are one after another on the shared "
        f"machine.\n\n{table}\n\n" + "\n".join(lines)
    )


def plot(results, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    problems = list(results)
    figure = Figure(figsize=(11, 4.0 * len(problems)), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(problems), 2, squeeze=False)
    for row, name in enumerate(problems):
        best_known = results[name]["best_known"]
        for col, (key, label) in enumerate((("rollouts", "rollouts"), ("wall_s", "wall time (s)"))):
            ax = axes[row, col]
            for run in results[name]["runs"]:
                y = np.asarray(run["best_so_far"], float)
                y = np.where(np.isfinite(y), y, np.nan)
                style = "--" if run["kind"].startswith("cma") else "-"
                ax.step(run[key], y, where="post", ls=style, label=run["method"])
            if best_known is not None:
                ax.axhline(0.99 * best_known, color="k", lw=0.8, ls=":", label="99% of best known")
            ax.set_xscale("log")
            ax.set_xlabel(label)
            ax.set_ylabel("best feasible speed (m/s)")
            ax.set_title(f"{name}: best feasible average speed so far")
            ax.grid(alpha=0.3)
            if best_known is not None:
                ax.set_ylim(0.8 * best_known, 1.02 * best_known)
            ax.legend(fontsize=8, loc="lower right")
    atomic_savefig(figure, path, dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke-size run")
    parser.add_argument(
        "--problems",
        choices=tuple(PROBLEM_SETS),
        default="viscous",
        help="G3 and G19 (viscous, the default), G3C and G19C (exact Coulomb ground), or G3R "
        "(G3C under torque-limited servos)",
    )
    parser.add_argument("--only", action="append", choices=tuple(FULL), help="some problems only")
    args = parser.parse_args(argv)
    settings = QUICK if args.quick else FULL
    problems = args.only or list(PROBLEM_SETS[args.problems])
    info = machine_info()
    print(
        f"machine: {info['platform']}, {info['cpu_model']} ({info['cpu_count']} CPUs, load "
        f"{info['load_average']}); JAX {info['jax']} on {info['jax_backend']}"
    )
    results = {}
    best_gaits = {}  # each problem's best feasible gait, for the problems that hold its family
    started = time.perf_counter()
    for name in problems:
        s = settings[name]
        print(f"\n{name}:")
        runs = []
        adam_runs = [(1, s["adam_steps"], "adam")] if s["adam_steps"] else []
        if s["starts"]:
            adam_runs.append((s["starts"], s["adam_steps"], "adam"))
        if "slsqp_steps" in s:
            adam_runs.append((1, s["slsqp_steps"], "slsqp"))
        for starts, steps, method in adam_runs:
            run = run_gradient(name, starts, steps, method=method)
            runs.append(run)
            print(f"  {run['method']:8s} best {run['best']}  ({run['total_wall_s']:.1f} s)")
        if "banded_steps" in s:
            run = run_banded(name, s["banded_steps"])
            runs.append(run)
            print(f"  {run['method']:8s} best {run['best']}  ({run['total_wall_s']:.1f} s)")
        if "lifted_steps" in s:
            for run in (
                run_lifted(name, s["lifted_steps"]),
                run_cma_lifted(name, s["lifted_cma_generations"], 1),
            ):
                runs.append(run)
                print(f"  {run['method']:8s} best {run['best']}  ({run['total_wall_s']:.1f} s)")
        for seed in s["cma_seeds"]:
            run = run_cma(name, s["cma_generations"], seed)
            runs.append(run)
            print(f"  {run['method']:8s} best {run['best']}  ({run['total_wall_s']:.1f} s)")
        random_runs = run_random_starts(name, s) if s["random_starts"] else []
        # One best known value per problem, over the random starts' runs too, and over the
        # best gait of the lateral family it holds (run before it), lifted and re-simulated.
        values = [r["best"] for r in runs + random_runs if r["best"] is not None]
        lifted = None
        family = LATERAL_FAMILY.get(name)
        if family in best_gaits:
            gait = lift(name, best_gaits[family])
            speed, power = verify(name, gait)
            limit = float(benchmark_problem(name)[4][0].max_power)
            lifted = {
                "from": family,
                "speed": speed,
                "power": power,
                "feasible": power <= limit,
                "gait": gait_summary(gait),
            }
            if lifted["feasible"]:
                values.append(speed)
        best_known = max(values) if values else None
        found = [r for r in runs + random_runs if r["best"] is not None]
        if found:
            best_gaits[name] = max(found, key=lambda r: r["best"])["best_gait"]
        for run in runs + random_runs:
            run["rollouts_to_1pct"], run["wall_s_to_1pct"] = (
                within(run, 0.99 * best_known) if best_known is not None else (None, None)
            )
            gait = run.pop("best_gait")
            if gait is not None:
                speed, power = verify(name, gait)
                run["verified_speed"], run["verified_power"] = speed, power
                run["best_gait_parameters"] = gait_summary(gait)
            else:
                run["verified_speed"] = run["verified_power"] = None
        initial = benchmark_problem(name)[1]
        v0, p0 = verify(name, initial)
        results[name] = {
            "best_known": best_known,
            "lifted_family_best": lifted,
            "initial_speed": v0,
            "initial_power": p0,
            "runs": runs,
        }
        if random_runs:
            for run in random_runs:
                run.update(settling(run))
            results[name]["random_starts"] = {
                "count": s["random_starts"],
                "seed": RANDOM_SEED,
                "adam_steps": s["adam_steps"],
                "gradient_steps": s.get("slsqp_steps", s["adam_steps"]),
                "banded_steps": s.get("banded_steps"),
                "lifted_steps": s.get("lifted_steps"),
                "lifted_cma_generations": s.get("lifted_cma_generations"),
                "cma_generations": s["cma_generations"],
                "cma_sigma": CMA_SIGMA,
                "settle_fraction": SETTLE_FRACTION,
                "settle_tolerance": SETTLE_TOLERANCE,
                "summary": summarise_random_starts(random_runs),
                "runs": random_runs,
            }
    elapsed = time.perf_counter() - started

    stem = "optimisation" + ("" if args.problems == "viscous" else f"-{args.problems}")
    stem += "-quick" if args.quick else ""
    headers = [
        "problem",
        "method",
        "best feasible v (m/s)",
        "re-simulated v / P (W)",
        "rollouts",
        "of which gradients",
        "rollouts to 1%",
        "wall to 1% (s)",
        "wall (s)",
        "warm-up (s)",
    ]
    rows = []
    for name, data in results.items():
        for run in data["runs"]:
            verified = (
                f"{run['verified_speed']:.5f} / {run['verified_power']:.5f}"
                if run["verified_speed"] is not None
                else None
            )
            rows.append(
                [
                    name,
                    run["method"],
                    run["best"],
                    verified,
                    run["rollouts"][-1],
                    run["gradient_evaluations"],
                    run["rollouts_to_1pct"],
                    run["wall_s_to_1pct"],
                    run["total_wall_s"],
                    run["warmup_s"],
                ]
            )
    table = markdown_table(headers, rows)
    notes = "\n".join(
        f"- {name}: best known {data['best_known']} m/s ({best_known_source(data)}); "
        f"the initial gait (the Adam and CMA-ES runs' start) has v = {data['initial_speed']:.5f} "
        f"m/s at P = {data['initial_power']:.4f} W."
        for name, data in results.items()
    )
    if args.problems in ("coulomb", "servo"):
        notes += (
            "\n- The power limit is on the mean net actuator power (5 W), which "
            "`MoreauTimeStepping` resolves at its default step (1 ms under the linearising "
            "controller, 0.5 ms under G3R's servos); its constant step makes a gait's "
            "values the same alone and in a batch."
        )
    else:
        notes += (
            "\n- Re-simulated alone, a gait's mean power differs from its value in a batch by "
            "up to about 1e-4 relative (the integrand |u_i dphi_i/dt| has kinks, which the "
            "adaptive steps resolve differently): CMA-ES's best gaits sit exactly on the "
            "limit and may re-simulate a hair above 1 W; Adam's stay 1e-3 inside it (the "
            "augmented Lagrangian's margin)."
        )
    for name, data in results.items():
        if "random_starts" in data:
            notes += "\n\n" + random_starts_section(name, data)
    text = (
        f"# Gait optimisation{TITLES[args.problems]}: "
        f"gradients through the rollout against CMA-ES{' (quick)' if args.quick else ''}\n\n"
        f"Machine: {info['platform']}, {info['cpu_model']}, {info['cpus_usable']} of "
        f"{info['cpu_count']} CPUs usable "
        f"(load {info['load_average']}), JAX {info['jax']}, float64. The machine is shared, so "
        "wall times are noisy.\n\n"
        "A gradient evaluation (forward and backward pass) counts as one rollout. "
        "'to 1%' is the first point at which the run's best feasible speed came within 1% of "
        "the best known value; '–' if it never did. Warm-up is the compilation (and one "
        "short run) before the timed run.\n\n"
        f"{table}\n\n{notes}\n"
    )
    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), text)
    atomic_write_json(
        os.path.join(RESULTS, f"{stem}.json"),
        {
            "machine": info,
            "settings": {p: settings[p] for p in problems},
            "elapsed_s": elapsed,
            "results": results,
        },
    )
    plot(results, os.path.join(RESULTS, f"{stem}.png"))
    print("\n" + table)
    print(f"\nwrote {os.path.join(RESULTS, stem)}.{{md,json,png}} in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
