r"""The workload W of the throughput benchmark, and the one place where the benchmarks use
jaxsnake's internals.

W: N = 10 links (l = 0.07 m, m = 1 kg), viscous friction c_t = 1, c_n = 10,
`LinearisingPD(kp=20, kd=5)`, lateral undulation with amplitude ~ U(0.2, 0.6), angular
frequency ~ U(1, 3) and phase shift ~ U(0.3, 0.9) drawn per rollout (fixed seed), from rest,
t1 = 10 s, rtol = 1e-6, atol = 1e-8, float64. Row b of the drawn parameters is the same
whatever the batch size, so a subset of W is its first rows.

Both benchmark scripts integrate batches through the engine directly (`integrate_batch`),
and the profile times pieces of it that no public call exposes (the scaling section reads
the compiled batch's memory, `rollout_memory_bytes`; `large_robots.py` forces the form of
the products with K and V, `product_form`). Every such use of a private
jaxsnake module is at the bottom of this file, each with the public call that does not yet
offer it, so that replacing them later is one edit here.
"""

from __future__ import annotations

import contextlib
import inspect

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import measure
from jaxsnake import _engine, _sweep, _trig, kinematics  # internals: used only at the bottom

# The robot, friction and controller.
N_LINKS, HALF_LENGTH, MASS = 10, 0.07, 1.0
CT, CN, KP, KD = 1.0, 10.0, 20.0, 5.0
# The horizon and tolerances; the tight ones are the accuracy reference's.
T1, RTOL, ATOL = 10.0, 1e-6, 1e-8
REF_RTOL, REF_ATOL = 1e-10, 1e-12
# The gait parameters' ranges, drawn uniformly per rollout.
RANGES = {"amplitude": (0.2, 0.6), "angular_frequency": (1.0, 3.0), "phase_shift": (0.3, 0.9)}
SEED = 20130101
ACCURACY_TARGET = 1e-5  # m, final CM position against the tight reference


# ----------------------------------------------------------------------------------------
# W
# ----------------------------------------------------------------------------------------


def draw_parameters(batch: int, seed: int = SEED) -> np.ndarray:
    """Gait parameters of W, shape `(B, 3)`: amplitude, angular frequency, phase shift.

    Row b is the same for every B, so a subset is the first rows of the full batch.
    """
    rng = np.random.default_rng(seed)
    low = np.array([r[0] for r in RANGES.values()])
    high = np.array([r[1] for r in RANGES.values()])
    return low + (high - low) * rng.random((batch, 3))


def make_robot(n_links: int = N_LINKS, friction=None) -> jaxsnake.SnakeRobot:
    friction = jaxsnake.ViscousFriction(CT, CN) if friction is None else friction
    return jaxsnake.SnakeRobot(n_links, HALF_LENGTH, MASS, friction)


def make_gait(params: np.ndarray) -> jaxsnake.LateralUndulation:
    p = jnp.asarray(params)
    return jaxsnake.LateralUndulation(p[:, 0], p[:, 1], p[:, 2])


def controller() -> jaxsnake.LinearisingPD:
    return jaxsnake.LinearisingPD(KP, KD)


def coulomb_friction() -> jaxsnake.CoulombFriction:
    """The smoothed Coulomb friction of the `coulomb` section, in place of W's viscous one."""
    return jaxsnake.CoulombFriction(mu_t=0.1, mu_n=1.0, smoothing=1e-3)


def final_positions(trajectory) -> np.ndarray:
    """CM positions at the last save time, shape `(B, 2)`."""
    return np.asarray(trajectory.x[:, -1, N_LINKS : N_LINKS + 2])


def broadcast_leaves(tree, batch: int):
    """Give every scalar array leaf a leading batch axis of size B (as the engine needs).

    Leaves that already have one (the per-rollout gait parameters) are kept.
    """
    return jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(a, (batch,)) if eqx.is_array(a) and jnp.ndim(a) == 0 else a,
        tree,
    )


# ----------------------------------------------------------------------------------------
# W through `jaxsnake.sweep`
# ----------------------------------------------------------------------------------------


def sweep_engines() -> tuple[str | None, ...]:
    """The `engine` choices of `jaxsnake.sweep`, its default first (None: it has only one)."""
    parameter = inspect.signature(jaxsnake.sweep).parameters.get("engine")
    if parameter is None:
        return (None,)
    return tuple(sorted(("per_rollout", "shared"), key=lambda e: e != parameter.default))


def default_solver_name() -> str:
    """The name of the solver `jaxsnake.sweep` picks for W."""
    return type(jaxsnake.default_solver(make_robot(), controller())).__name__


def timed_sweep(robot, gait, ctrl, t1, *, repeats, ts=None, **kwargs):
    """Time `jaxsnake.sweep`; the warm-up runs a very short horizon with the same shapes,
    so that `Timing.first` is the compile time."""
    ts = jnp.asarray([t1]) if ts is None else jnp.asarray(ts)
    short = 1e-3
    return measure(
        lambda: jaxsnake.sweep(robot, gait, ctrl, t1, ts=ts, rtol=RTOL, atol=ATOL, **kwargs),
        warmup_fn=lambda: jaxsnake.sweep(
            robot, gait, ctrl, short, ts=ts * (short / t1), rtol=RTOL, atol=ATOL, **kwargs
        ),
        repeats=repeats,
    )


# ----------------------------------------------------------------------------------------
# jaxsnake internals: the only uses of private modules in the benchmarks
# ----------------------------------------------------------------------------------------

# `jaxsnake.sweep` does not report the chunk size it picks.
DEFAULT_CHUNK_SIZE = _sweep.DEFAULT_CHUNK_SIZE


def integrate_batch(robot, gaits, ctrl, x0, t1, ts, *, solver=None, rtol=RTOL, atol=ATOL):
    """Rollouts of one robot and controller under a batch of gaits (every array leaf of
    `gaits` leads with B), integrated from t = 0 as one system, reverse-differentiable
    (`RecursiveCheckpointAdjoint`), with failures reported in `success` rather than raised.

    `solver=None` is `jaxsnake.default_solver`'s choice. **Returns:** a batched `Trajectory`.
    """
    # `jaxsnake.sweep` cuts a batch into chunks (grouped by gait rate) and
    # `jaxsnake.simulate` runs one rollout: no public call integrates a whole batch as one
    # system, which the gradient section, the profile and `optimisation.py` time.
    batch = x0.shape[0]
    robot = _engine.broadcast_batch_axis(robot, batch)
    ctrl = _engine.broadcast_batch_axis(ctrl, batch)
    options = _engine.resolve_options(
        robot, ctrl, solver=solver, rtol=rtol, atol=atol,
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
    )  # fmt: skip
    return _engine.integrate(robot, gaits, ctrl, x0, 0.0, t1, ts, options, throw=False)


def rollout_memory_bytes(robot, gaits, ctrl, t1, ts=None) -> float | None:
    """Working memory per rollout of `integrate_batch` on the rollouts of `gaits` (W's
    gaits: the per-rollout parameters lead with B, scalars are shared): the compiled call's temporary buffers as XLA's
    `memory_analysis()` reports them (its arguments and outputs left out), divided by B.
    None where the backend reports no analysis.

    Compiled only, never run: it costs one compilation.
    """
    # No public call exposes the compiled rollout, and `jaxsnake.sweep` compiles its own.
    ts = jnp.asarray([t1]) if ts is None else jnp.asarray(ts)
    batch = max(jnp.shape(a)[0] for a in jax.tree_util.tree_leaves(gaits) if jnp.ndim(a) > 0)
    x0 = jnp.zeros((batch, 2 * robot.n_links + 4))
    arrays, static = eqx.partition(broadcast_leaves(gaits, batch), eqx.is_array)

    def rollouts(arrays, x0):
        trajectory = integrate_batch(robot, eqx.combine(arrays, static), ctrl, x0, t1, ts)
        return trajectory.x, trajectory.u

    analysis = jax.jit(rollouts).lower(arrays, x0).compile().memory_analysis()
    return None if analysis is None else analysis.temp_size_in_bytes / batch


@contextlib.contextmanager
def product_form(form: str):
    """Within the block, the products with K, K^T and V are `"dense"` (the cached N x N
    matrices) or `"linear"` (the O(N) passes along the chain) whatever N. Trace inside it."""
    # jaxsnake picks the form by N alone (`kinematics.DENSE_PRODUCT_MAX_LINKS`, where the
    # two cross); no public call forces one, which `large_robots.py` compares.
    saved = kinematics.DENSE_PRODUCT_MAX_LINKS
    kinematics.DENSE_PRODUCT_MAX_LINKS = {"dense": 2**62, "linear": 1}[form]
    try:
        yield
    finally:
        kinematics.DENSE_PRODUCT_MAX_LINKS = saved


def vector_field(robot, gait, ctrl, t, y):
    """The engine's vector field on a batch-minor state `(2N+6, B)`: the closed loop (2.35)
    and its two work quadratures; every array leaf of robot, gait and controller leads with B."""
    # No public call evaluates the engine's vector field alone (the profile times it).
    return _engine._vector_field(t, y, (robot, gait, ctrl))


def polynomial_sincos(x):
    """sin and cos from multiplies and adds only: the vectorisable kernels jaxsnake uses."""
    # jaxsnake does not export them (the profile times them against XLA's sin and cos).
    return _trig.sincos(x)


# ----------------------------------------------------------------------------------------
# WC: W with exact Coulomb ground friction
# ----------------------------------------------------------------------------------------


def wc_friction() -> jaxsnake.CoulombFriction:
    """The ground friction of WC, the Coulomb workload: W with the anisotropic Coulomb law
    (2.17)–(2.19), mu_t = 0.1, mu_n = 1, exact (no smoothing)."""
    return jaxsnake.CoulombFriction(mu_t=0.1, mu_n=1.0)


def wd_friction() -> jaxsnake.DirectionalCoulombFriction:
    """The ground friction of WD: W with directional Coulomb friction at Hu et al.'s
    snake-on-cloth coefficients (forward 0.11, backward 0.14, normal 0.20), exact."""
    return jaxsnake.DirectionalCoulombFriction(mu_forward=0.11, mu_backward=0.14, mu_normal=0.20)
