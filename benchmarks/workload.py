r"""The workload W of the throughput benchmark, and the one place where the benchmarks use
jaxsnake's internals.

W: N = 10 links (l = 0.07 m, m = 1 kg), viscous friction c_t = 1, c_n = 10,
`LinearisingPD(kp=20, kd=5)`, lateral undulation with amplitude ~ U(0.2, 0.6), angular
frequency ~ U(1, 3) and phase shift ~ U(0.3, 0.9) drawn per rollout (fixed seed), from rest,
t1 = 10 s, rtol = 1e-6, atol = 1e-8, float64. Row b of the drawn parameters is the same
whatever the batch size, so a subset of W is its first rows.

`throughput.py`, `optimisation.py` and `large_robots.py` run rollouts through public calls
only: `jaxsnake.sweep`, and `jaxsnake.simulate` on a batch (with `chunk_size` equal to the
batch where a batch is integrated as one system). What they need that no public call
offers is at the bottom of this file, each with the reason: the default chunk size of
`sweep`, the engine's vector field alone, the polynomial sin and cos, and forcing the form
of the products with K and V. Besides the atomic file helper that `_util.py` shares with
the package, those are these scripts' only uses of jaxsnake's private modules.
"""

from __future__ import annotations

import contextlib
import inspect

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
# W as one system, through the batched `jaxsnake.simulate`
# ----------------------------------------------------------------------------------------


def rollout_memory_bytes(robot, gaits, ctrl, t1, ts=None) -> float | None:
    """Working memory per rollout of the rollouts of `gaits` (W's gaits: the per-rollout
    parameters lead with B, scalars are shared) integrated as one system, the public
    batched `jaxsnake.simulate` with `chunk_size` = B: the compiled call's temporary
    buffers as XLA's `memory_analysis()` reports them (its arguments and outputs left out),
    divided by B. None where the backend reports no analysis.

    Compiled only, never run: it costs one compilation. `jaxsnake.sweep` compiles its own
    chunk function, which this one integrates the same way (one chunk, one system).
    """
    ts = jnp.asarray([t1]) if ts is None else jnp.asarray(ts)
    batch = max(jnp.shape(a)[0] for a in jax.tree_util.tree_leaves(gaits) if jnp.ndim(a) > 0)
    arrays, static = eqx.partition(gaits, eqx.is_array)

    def rollouts(arrays):
        trajectory = jaxsnake.simulate(
            robot, eqx.combine(arrays, static), ctrl, t1, ts=ts, rtol=RTOL, atol=ATOL,
            chunk_size=batch,
        )  # fmt: skip
        return trajectory.x, trajectory.u

    analysis = jax.jit(rollouts).lower(arrays).compile().memory_analysis()
    return None if analysis is None else analysis.temp_size_in_bytes / batch


# ----------------------------------------------------------------------------------------
# jaxsnake internals: what no public call offers
# ----------------------------------------------------------------------------------------
# With `_util.py`'s atomic file helper, these are the only uses of jaxsnake's private
# modules by `throughput.py`, `optimisation.py` and `large_robots.py`.

#: The rollouts `jaxsnake.sweep` integrates together per device when `chunk_size` is not
#: given. Internal because `sweep` neither exports nor reports the chunk size it picks.
DEFAULT_CHUNK_SIZE = _sweep.DEFAULT_CHUNK_SIZE


@contextlib.contextmanager
def product_form(form: str):
    """Within the block, the products with K, K^T and V are `"dense"` (the cached N x N
    matrices) or `"linear"` (the O(N) passes along the chain) whatever N. Trace inside it.

    Internal because jaxsnake picks the form by N alone
    (`kinematics.DENSE_PRODUCT_MAX_LINKS`, where the two cross) and no public call forces
    one, which `large_robots.py` must do to compare them at the same N.
    """
    saved = kinematics.DENSE_PRODUCT_MAX_LINKS
    kinematics.DENSE_PRODUCT_MAX_LINKS = {"dense": 2**62, "linear": 1}[form]
    try:
        yield
    finally:
        kinematics.DENSE_PRODUCT_MAX_LINKS = saved


def vector_field(robot, gait, ctrl, t, y):
    """The engine's vector field on a batch-minor state `(2N+6, B)`: the closed loop (2.35)
    and its two work quadratures; every array leaf of robot, gait and controller leads with B.

    Internal because the cost per evaluation of the field the engine integrates, apart from
    the solver's steps around it, is what the profile and `large_robots.py` time: the public
    `jaxsnake.dynamics` is the open-loop model (2.35) of one rollout given its torques,
    without the controller, the batch-minor layout or the quadratures, and every public
    rollout call wraps the field in a solve.
    """
    return _engine._vector_field(t, y, (robot, gait, ctrl))


def polynomial_sincos(x):
    """sin and cos from multiplies and adds only: the vectorisable kernels jaxsnake uses.

    Internal because jaxsnake does not export them, and the profile times them alone against
    XLA's sin and cos (inside a rollout they cannot be told apart from the rest of the field).
    """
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
