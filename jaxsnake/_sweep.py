r"""Batched and grid sweeps: many rollouts at once, in chunks, resumable, on every device.

`sweep` runs a batch of B rollouts: give any array leaf of the robot, its friction law,
the gait or the controller one more leading axis than it naturally has, e.g.

```python
gait = jaxsnake.LateralUndulation(
    amplitude=jnp.linspace(0.1, 0.6, 4096), angular_frequency=2.0, phase_shift=0.5
)
trajectory = jaxsnake.sweep(robot, gait, controller, t1=10.0, chunk_size=1024)
trajectory.average_forward_velocity()  # shape (4096,)
```

A leaf's natural number of dimensions is read from its field's metadata
(`eqx.field(metadata={"ndim": 1})` for a per-joint vector, 0 otherwise), so a
`JointGait` whose `amplitudes` have shape `(B, N-1)` is a batch of B gaits. Unbatched
leaves are shared by every rollout.

How the batch is run:

- **Chunks.** The batch is cut into chunks of `chunk_size` rollouts; the last is padded
  (by repeating a rollout) to the same size, so one compiled function serves every chunk
  and memory stays bounded whatever B is.
- **Engines.** By default (`engine="shared"`) a chunk is integrated as one system by the
  engine of `jaxsnake.simulate`: one adaptive step for the whole chunk, accepted only
  when every rollout's own error norm is within tolerance, so the chunk runs as dense
  array arithmetic. With `engine="per_rollout"` every rollout of a chunk has its own
  adaptive steps, integrated side by side under `jax.vmap`; implicit solvers
  (`diffrax.Kvaerno5`, the default for stiff problems such as `TorquePD`) always work
  this way, so that the Newton iterations see B small Jacobians rather than one dense
  $(BD)^2$ one.
- **Order.** With the shared engine a chunk's step is the smallest its rollouts need, and
  with the per-rollout engine a chunk runs until its slowest rollout is done, so the
  rollouts are grouped before they are cut into chunks: sorted by how fast their gait
  references move (the RMS of $\ddot\phi_{\mathrm{ref}}$ over the RMS of
  $\dot\phi_{\mathrm{ref}}$ over $[t_0, t_1]$, the angular frequency for a sinusoidal
  gait), so that slow gaits share steps with slow gaits. The `Trajectory` comes back in
  the batch's own order. On the benchmark workload (2048 rollouts, frequencies drawn over
  a 3:1 range) this cut the mean shared steps per chunk from 87 to 77.
  `group_by_timescale=False` keeps the batch order.
- **Failures.** A rollout that does not reach `t1` with a finite state poisons the
  shared step of its whole chunk, so with the shared engine a chunk with a failure is
  integrated again rollout by rollout. Only the rollouts that fail on their own are
  flagged: their `Trajectory.success` is False, their states, torques and energies are NaN, and a
  `RuntimeWarning` says how many failed. No value is silently NaN.
- **Resuming.** With `checkpoint_dir`, every finished chunk is written to disk
  atomically under a key hashed from everything that determines the result (the leaves'
  values and the structure of robot, gait and controller, the initial states, the times,
  the tolerances, the solver and the chunk size). An interrupted sweep (Ctrl-C, a job time
  limit) that is started again with the same arguments loads the finished chunks and
  computes only the rest.
- **Devices.** Each chunk is sharded over a one-dimensional `jax.sharding.Mesh` of all
  devices (or of `devices`) along the batch axis, with the chunk size rounded up to a
  multiple of the device count. Under `jax.shard_map` every device integrates its share
  of the rollouts as a system of its own, so the devices never wait for each other
  within a chunk. On a CPU, make one XLA host device per core and keep each on one thread,
  before JAX is imported: `XLA_FLAGS="--xla_force_host_platform_device_count=<cores>
  --xla_cpu_multi_thread_eigen=false"`. On the benchmark workload, on 2 cores, this ran
  1.6 times faster than one loop partitioned over the two devices, and 2.3 times faster
  than one device.

**Across several hosts.** The same sweep runs unchanged on a cluster. Every host runs the
same script, calling `jax.distributed.initialize()` before anything else uses JAX (on
SLURM and Cloud TPU it reads the coordinator address, the process count and the process id
from the environment; elsewhere pass them as arguments):

```python
import jax

jax.distributed.initialize()

import jaxsnake

trajectory = jaxsnake.sweep(robot, gait, controller, 10.0, chunk_size=8192,
                            checkpoint_dir="sweep-checkpoints")
```

`jax.devices()` then lists the devices of every host, the mesh spans them all, and each
chunk is split across the whole cluster; the results are gathered so that every host
returns the full `Trajectory`. Every host writes the chunks it has finished (atomically,
so hosts sharing a file system write the same file safely), and a restarted job resumes
on every host alike.

`grid_sweep` runs the Cartesian product of named parameter values and returns an
`xarray.Dataset` of locomotion measures with one dimension per parameter.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._files import atomic_path
from .control import AbstractController
from .gaits import as_gait
from .robot import SnakeRobot
from .simulate import DEFAULT_MAX_STEPS, Trajectory, check_times, default_solver, integrate

__all__ = ["sweep", "grid_sweep", "DEFAULT_CHUNK_SIZE"]

# Rollouts per chunk on a CPU device: small enough that a chunk's arrays stay in cache
# (measured on the benchmark workload with the shared engine and Dopri8: 128 costs 13%
# less CPU per rollout than 256, and 64 and 1024 cost more).
DEFAULT_CHUNK_SIZE = 128
_ROOTS = ("robot", "gait", "controller")
# The per-rollout arrays an engine returns; the robot and the save times come from the inputs.
_OUTPUTS = ("x", "u", "work", "absolute_work", "period", "success", "num_steps")
_FORMAT = "jaxsnake-sweep-1"


# ----------------------------------------------------------------------------------------
# Leaves and their batch axes
# ----------------------------------------------------------------------------------------


def _key_name(key) -> str:
    if isinstance(key, jax.tree_util.GetAttrKey):
        return f".{key.name}"
    if isinstance(key, jax.tree_util.SequenceKey):
        return f"[{key.idx}]"
    if isinstance(key, jax.tree_util.DictKey):
        return f"[{key.key!r}]"
    return f"[{key}]"


def _natural_ndim(root, keys) -> int:
    """The `ndim` metadata of the innermost equinox Module field on the path, else 0."""
    ndim, node = 0, root
    for key in keys:
        if isinstance(node, eqx.Module) and isinstance(key, jax.tree_util.GetAttrKey):
            fields = {f.name: f for f in dataclasses.fields(node)}
            field = fields.get(key.name)
            ndim = 0 if field is None else int(field.metadata.get("ndim", 0))
            node = getattr(node, key.name)
        elif isinstance(key, jax.tree_util.SequenceKey):
            node = node[key.idx]
        elif isinstance(key, jax.tree_util.DictKey):
            node = node[key.key]
        else:
            break
    return ndim


@dataclasses.dataclass(frozen=True)
class _Leaf:
    path: str  # e.g. "robot.friction.cn"
    value: object  # a NumPy array for an array leaf, else the leaf itself
    natural_ndim: int

    @property
    def is_array(self) -> bool:
        return isinstance(self.value, np.ndarray)

    @property
    def name(self) -> str:
        return re.split(r"[.\[]", self.path)[-1].rstrip("]")


def _leaves(trees: tuple) -> tuple[list[_Leaf], jax.tree_util.PyTreeDef]:
    """Every leaf of `(robot, gait, controller)` with its dotted path and natural ndim.

    Static fields are part of the tree structure and None fields have no leaves, so
    neither appears.
    """
    flat, treedef = jax.tree_util.tree_flatten_with_path(trees)
    leaves = []
    for keys, value in flat:
        root = _ROOTS[keys[0].idx]
        path = root + "".join(_key_name(k) for k in keys[1:])
        ndim = _natural_ndim(trees[keys[0].idx], keys[1:])
        if eqx.is_array(value):
            value = np.asarray(value)
        leaves.append(_Leaf(path, value, ndim))
    return leaves, treedef


def _batch_size(leaves: list[_Leaf], x0: np.ndarray, state_size: int) -> tuple[int, set[str]]:
    """The common batch size B and the paths of the batched leaves; ValueError on mismatch."""
    first: tuple[str, int] | None = None
    batched = set()
    candidates = [(leaf.path, leaf.value, leaf.natural_ndim) for leaf in leaves if leaf.is_array]
    candidates.append(("x0", x0, 1))
    for path, value, natural in candidates:
        if value.ndim <= natural:
            continue
        if value.ndim > natural + 1:
            raise ValueError(
                f"{path} has shape {value.shape}: at most one leading batch axis is allowed "
                f"on a leaf of {natural} dimension(s)"
            )
        size = value.shape[0]
        if first is None:
            first = (path, size)
        elif size != first[1]:
            raise ValueError(
                f"{path} has batch size {size} but {first[0]} has {first[1]}; every batched "
                "leaf must have the same leading batch size"
            )
        batched.add(path)
    if x0.shape[-1] != state_size:
        raise ValueError(
            f"x0 must have shape ({state_size},) or (B, {state_size}) (the state "
            f"[theta, p, theta_dot, p_dot]), got shape {x0.shape}"
        )
    return (1 if first is None else first[1]), batched


def _take(leaves, batched, index: np.ndarray) -> list:
    """The leaves of the rollouts `index`, each with a leading axis of len(index)."""
    out = []
    for leaf in leaves:
        if not leaf.is_array:
            out.append(leaf.value)
        elif leaf.path in batched:
            out.append(leaf.value[index])
        else:
            out.append(np.broadcast_to(leaf.value, (len(index),) + leaf.value.shape))
    return out


# ----------------------------------------------------------------------------------------
# The order of the rollouts
# ----------------------------------------------------------------------------------------

# Times at which the gait references are sampled to rank the rollouts by their rate.
_RATE_SAMPLES = 64


@eqx.filter_jit
def _reference_rates(gait, n_joints: int, t0, t1) -> jax.Array:
    """Every rollout's RMS of phi_ddot_ref over RMS of phi_dot_ref on [t0, t1], shape (B,).

    Every array leaf of `gait` leads with B. It is the angular frequency of a sinusoidal
    gait, and 0 for a gait that does not move.
    """
    ts = jnp.linspace(t0, t1, _RATE_SAMPLES)

    def rate(gait):
        _, phi_dot, phi_ddot = jax.vmap(lambda t: gait(t, n_joints))(ts)
        speed, acceleration = jnp.sum(phi_dot**2), jnp.sum(phi_ddot**2)
        return jnp.where(speed > 0, jnp.sqrt(acceleration / jnp.where(speed > 0, speed, 1)), 0)

    return eqx.filter_vmap(rate, in_axes=eqx.if_array(0))(gait)


def _timescale_order(leaves, treedef, batched, batch: int, n_links: int, t0, t1) -> np.ndarray:
    """The batch's rollouts sorted by their gait references' rate (stable: ties keep
    their order); the identity when no leaf of the gait is batched."""
    if not any(path.startswith("gait.") for path in batched):
        return np.arange(batch)
    gait = jax.tree_util.tree_unflatten(treedef, _take(leaves, batched, np.arange(batch)))[1]
    # Rounded to single precision, so that hosts whose last bits differ agree on the order.
    rates = np.asarray(_reference_rates(gait, n_links - 1, t0, t1)).astype(np.float32)
    order = np.argsort(np.where(np.isfinite(rates), rates, np.inf), kind="stable")
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        order = np.asarray(multihost_utils.broadcast_one_to_all(order))
    return order


# ----------------------------------------------------------------------------------------
# The compiled chunk
# ----------------------------------------------------------------------------------------


def _add_axis(tree):
    return jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, tree)


def _drop_axis(tree):
    return jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, tree)


@eqx.filter_jit
def _solve_chunk(
    robot, gait, controller, x0, t0, t1, ts, solver, rtol, atol, max_steps, adjoint, dt0,
    separate, *, mesh: Mesh | None = None,
):  # fmt: skip
    """One chunk's outputs; with `separate`, every rollout has its own adaptive steps.

    With a `mesh` of several devices, every device integrates its own slice of the chunk
    as a system of its own (`jax.shard_map`): the devices' solver loops then run without
    waiting for each other at every step, as one loop partitioned over them would. An
    implicit solver's linear solves (lineax) do not trace inside `shard_map` in this JAX
    version ("pytree does not match out_structure"), so its chunks are partitioned by
    XLA instead, as one loop.
    """
    implicit = isinstance(solver, diffrax.AbstractImplicitSolver)
    if mesh is not None and mesh.size > 1 and not implicit:
        arrays, static = eqx.partition((robot, gait, controller, x0), eqx.is_array)
        times = (t0, t1, ts)

        def local(arrays, times):
            robot, gait, controller, x0 = eqx.combine(arrays, static)
            return _solve_local(
                robot, gait, controller, x0, *times, solver, rtol, atol, max_steps, adjoint,
                dt0, separate,
            )  # fmt: skip

        replicated = jax.tree_util.tree_map(lambda _: PartitionSpec(), times)
        return jax.shard_map(
            local,
            mesh=mesh,
            in_specs=(PartitionSpec("batch"), replicated),
            out_specs=PartitionSpec("batch"),
            check_vma=False,
        )(arrays, times)
    return _solve_local(
        robot, gait, controller, x0, t0, t1, ts, solver, rtol, atol, max_steps, adjoint, dt0,
        separate,
    )  # fmt: skip


def _solve_local(
    robot, gait, controller, x0, t0, t1, ts, solver, rtol, atol, max_steps, adjoint, dt0, separate
):
    options = dict(
        solver=solver,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        adjoint=adjoint,
        throw=False,
        dt0=dt0,
    )
    if separate:

        def one(robot, gait, controller, x0):
            trajectory = integrate(
                _add_axis(robot),
                _add_axis(gait),
                _add_axis(controller),
                x0[None],
                t0,
                t1,
                ts,
                **options,
            )
            return _drop_axis(trajectory)

        mapped = eqx.if_array(0)
        trajectory = eqx.filter_vmap(one, in_axes=(mapped, mapped, mapped, 0))(
            robot, gait, controller, x0
        )
    else:
        trajectory = integrate(robot, gait, controller, x0, t0, t1, ts, **options)
    ok = trajectory.success
    # A failed rollout carries no numbers that could be mistaken for results.
    nan_unless_ok = lambda a: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, jnp.nan)
    return dict(
        x=nan_unless_ok(trajectory.x),
        u=nan_unless_ok(trajectory.u),
        work=nan_unless_ok(trajectory.work),
        absolute_work=nan_unless_ok(trajectory.absolute_work),
        period=trajectory.period,
        success=ok,
        num_steps=trajectory.num_steps,
    )


def _place(tree, sharding: NamedSharding):
    """Put every array leaf (leading axis = the chunk) on the mesh, split along the batch."""

    def put(a):
        if not isinstance(a, np.ndarray):
            return a
        a = np.ascontiguousarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])

    return jax.tree_util.tree_map(put, tree)


def _to_host(tree) -> dict[str, np.ndarray]:
    def get(a):
        if a.is_fully_addressable:
            return np.asarray(a)
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))

    return {k: get(v) for k, v in tree.items()}


# ----------------------------------------------------------------------------------------
# Checkpoints
# ----------------------------------------------------------------------------------------


def _stable_repr(value) -> str:
    """A description of a non-array value that is the same in every process."""
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))


def _sweep_key(leaves, treedef, parts: dict) -> str:
    from . import __version__

    digest = hashlib.sha256()

    def add(text: str):
        digest.update(text.encode())
        digest.update(b"\0")

    add(_FORMAT)
    add(__version__)
    add(re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef)))
    for leaf in leaves:
        add(leaf.path)
        if leaf.is_array:
            array = np.ascontiguousarray(leaf.value)
            add(f"{array.dtype.str}{array.shape}")
            digest.update(array.tobytes())
        else:
            add(_stable_repr(leaf.value))
    for name in sorted(parts):
        value = parts[name]
        add(name)
        if isinstance(value, np.ndarray):
            add(f"{value.dtype.str}{value.shape}")
            digest.update(np.ascontiguousarray(value).tobytes())
        else:
            add(_stable_repr(value))
    return digest.hexdigest()[:24]


def _chunk_path(directory: str, index: int) -> str:
    return os.path.join(directory, f"chunk-{index:06d}.npz")


def _write_chunk(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Write one finished chunk atomically: a temporary file in the same folder, then rename."""
    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        np.savez(file, **arrays)


def _read_chunk(path: str, shapes: dict[str, tuple]) -> dict[str, np.ndarray] | None:
    """A chunk from disk, or None if it is missing or not the expected one."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as data:
            arrays = {name: np.array(data[name]) for name in _OUTPUTS}
    except (OSError, KeyError, ValueError, EOFError):
        return None
    if any(arrays[name].shape != shapes[name] for name in _OUTPUTS):
        return None
    return arrays


def _compute_chunk(
    args, *, separate: bool, fallback: bool, mesh: Mesh | None = None
) -> dict[str, np.ndarray]:
    """Integrate one chunk; if the shared step failed, integrate it again rollout by rollout."""
    out = _to_host(_solve_chunk(*args, separate, mesh=mesh))
    if fallback and not separate and not out["success"].all():
        out = _to_host(_solve_chunk(*args, True, mesh=mesh))
    return out


# ----------------------------------------------------------------------------------------
# sweep
# ----------------------------------------------------------------------------------------


def sweep(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    t1,
    *,
    ts=None,
    x0=None,
    t0=0.0,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    checkpoint_dir: str | os.PathLike | None = None,
    devices=None,
    dt0=None,
    engine: str = "shared",
    group_by_timescale: bool = True,
) -> Trajectory:
    r"""Simulate a batch of B rollouts that differ in any parameters and initial states.

    Every rollout is the `jaxsnake.simulate` of its own parameters to solver tolerance;
    see the module documentation for the chunks, the engines, failures, resuming and
    devices.

    **Arguments:**

    - `robot`, `gait`, `controller`: as for `simulate`, except that any array leaf may carry
      one extra leading batch axis of size B (e.g. `amplitude=jnp.linspace(0.1, 0.6, B)`,
      or `JointGait` amplitudes of shape `(B, N-1)`). Every batched leaf must have the same
      B; unbatched leaves are shared by all rollouts. Nothing batched gives B = 1.
    - `t1`: the final time (s), shared by all rollouts.
    - `ts`: save times in `[t0, t1]`, shared; defaults to `(t1,)`.
    - `x0`: the initial state, shape `(2N+4,)` for all rollouts or `(B, 2N+4)` for one
      each; defaults to the robot at rest, straight, at the origin.
    - `t0`: the initial time (s).
    - `solver`: a Diffrax solver; defaults to `jaxsnake.default_solver(robot, controller)`.
      An implicit solver (`diffrax.AbstractImplicitSolver`) integrates each rollout
      separately, an explicit one the whole chunk as one system.
    - `rtol`, `atol`: tolerances of the adaptive step, met by every rollout.
    - `max_steps`: each integration's step budget (default 65536).
    - `adjoint`: as for `simulate`; it matters only when the sweep is differentiated.
    - `chunk_size`: rollouts integrated at once (default 128 per device, and never more
      than B), rounded up to a multiple of the device count. It bounds memory; on a GPU a
      larger chunk (thousands) keeps the device busy.
    - `progress`: show a `tqdm` progress bar over the chunks.
    - `checkpoint_dir`: a folder to keep finished chunks in, so that an interrupted sweep
      resumes where it stopped when run again with the same arguments. A gait given as a
      Python function enters the key by its name only: after changing its code, use a
      fresh folder.
    - `devices`: the devices to shard each chunk over; defaults to `jax.devices()`.
    - `dt0`: initial step; chosen automatically when None.
    - `engine`: `"shared"` (the default) integrates a chunk as one system with one adaptive
      step that every rollout's error norm must accept: it takes as many steps as the
      union of the rollouts' hardest moments, but avoids the masking of a vmapped while
      loop. `"per_rollout"` gives every rollout its own adaptive steps, integrated side by
      side under `jax.vmap`. On the benchmark workload (frequencies drawn over a 3:1 range,
      Dopri8, chunks grouped by gait rate) the shared engine took 77 steps per chunk on
      average (at most 88) against 71 on average (at most 101) for a rollout alone, and
      cost a third as much. Implicit solvers always integrate rollouts separately.
    - `group_by_timescale`: cut the batch into chunks in order of how fast the gait
      references move (see the module documentation), rather than in the batch's order.
      Either way every rollout is integrated to tolerance and returned in batch order.

    **Returns:** a `Trajectory` whose arrays (and whose `robot`'s leaves) lead with B, in the
    order of the batch. `success[b]` is False for a rollout that failed; its `x`, `u`,
    `work` and `absolute_work` are then NaN.

    **Raises:** `ValueError` naming the leaf when batch sizes differ, or naming the
    argument when an argument is out of range; `TypeError` for a controller that is not a
    jaxsnake controller.
    """
    gait = as_gait(gait)
    if not isinstance(robot, SnakeRobot):
        raise TypeError(f"robot must be a jaxsnake SnakeRobot, got {type(robot).__name__}")
    if not isinstance(controller, AbstractController):
        raise TypeError(
            "controller must be a jaxsnake controller such as LinearisingPD, "
            f"got {type(controller).__name__}"
        )
    t0, t1, ts = check_times(t0, t1, ts)
    t0, t1, ts = np.asarray(t0), np.asarray(t1), np.asarray(ts)
    state_size = robot.state_size
    x0 = np.zeros(state_size, ts.dtype) if x0 is None else np.asarray(x0)
    if not np.issubdtype(x0.dtype, np.floating):
        x0 = x0.astype(ts.dtype)
    if x0.ndim not in (1, 2):
        raise ValueError(
            f"x0 must have shape ({state_size},) or (B, {state_size}), got shape {x0.shape}"
        )
    solver = default_solver(robot, controller) if solver is None else solver
    if not isinstance(solver, diffrax.AbstractSolver):
        raise TypeError(f"solver must be a Diffrax solver, got {type(solver).__name__}")
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    max_steps = DEFAULT_MAX_STEPS if max_steps is None else int(max_steps)
    if max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps}")
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    chunk_size = DEFAULT_CHUNK_SIZE * len(devices) if chunk_size is None else chunk_size
    if isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")

    trees = (robot, gait, controller)
    leaves, treedef = _leaves(trees)
    batch, batched = _batch_size(leaves, x0, state_size)
    if x0.ndim == 1:
        x0 = np.broadcast_to(x0, (batch, state_size))

    n_devices = len(devices)
    chunk = math.ceil(min(int(chunk_size), batch) / n_devices) * n_devices
    n_chunks = math.ceil(batch / chunk)
    if engine not in ("per_rollout", "shared"):
        raise ValueError(f"engine must be 'per_rollout' or 'shared', got {engine!r}")
    separate = engine == "per_rollout" or isinstance(solver, diffrax.AbstractImplicitSolver)
    if not isinstance(group_by_timescale, bool):
        raise TypeError(f"group_by_timescale must be True or False, got {group_by_timescale!r}")
    # The rollouts in the order they are integrated: chunk i holds order[i*chunk:(i+1)*chunk].
    order = (
        _timescale_order(leaves, treedef, batched, batch, robot.n_links, t0, t1)
        if group_by_timescale and batch > chunk // n_devices
        else np.arange(batch)
    )
    sharding = NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))

    directory = None
    if checkpoint_dir is not None:
        key = _sweep_key(
            leaves,
            treedef,
            dict(
                x0=np.ascontiguousarray(x0),
                t0=t0,
                t1=t1,
                ts=ts,
                rtol=rtol,
                atol=atol,
                solver=solver,
                max_steps=max_steps,
                adjoint=adjoint,
                dt0=dt0,
                chunk=chunk,
                batch=batch,
                separate=separate,
                order=order,
            ),
        )
        directory = os.path.join(os.fspath(checkpoint_dir), f"sweep-{key}")
        os.makedirs(directory, exist_ok=True)

    n_save = ts.shape[0]
    shapes = lambda n: dict(
        x=(n, n_save, state_size),
        u=(n, n_save, robot.n_links - 1),
        work=(n, n_save),
        absolute_work=(n, n_save),
        period=(n,),
        success=(n,),
        num_steps=(n,),
    )

    from tqdm.auto import tqdm

    options = (t0, t1, ts, solver, rtol, atol, max_steps, adjoint, dt0)
    pieces = []
    with tqdm(total=n_chunks, desc="sweep", unit="chunk", disable=not progress) as bar:
        for index in range(n_chunks):
            start = index * chunk
            n_valid = min(chunk, batch - start)
            path = None if directory is None else _chunk_path(directory, index)
            arrays = None if path is None else _read_chunk(path, shapes(n_valid))
            if arrays is None:
                rows = order[np.minimum(np.arange(start, start + chunk), batch - 1)]
                parts = jax.tree_util.tree_unflatten(treedef, _take(leaves, batched, rows))
                args = _place((*parts, x0[rows]), sharding) + options
                out = _compute_chunk(args, separate=separate, fallback=True, mesh=sharding.mesh)
                arrays = {name: out[name][:n_valid] for name in _OUTPUTS}
                if path is not None:
                    _write_chunk(path, arrays)
            pieces.append(arrays)
            bar.update(1)

    # Back from the order of integration to the batch's own order.
    position = np.argsort(order)
    out = {name: np.concatenate([p[name] for p in pieces])[position] for name in _OUTPUTS}
    n_failed = int(batch - out["success"].sum())
    if n_failed:
        warnings.warn(
            f"sweep: {n_failed} of {batch} rollouts failed (step budget exhausted or a "
            "non-finite state); their Trajectory.success is False and their states are NaN",
            RuntimeWarning,
            stacklevel=2,
        )
    everything = _take(leaves, batched, np.arange(batch))
    robot_batched = jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(a) if isinstance(a, np.ndarray) else a for a in everything]
    )[0]
    return Trajectory(
        ts=jnp.broadcast_to(jnp.asarray(ts), (batch, n_save)),
        x=jnp.asarray(out["x"]),
        u=jnp.asarray(out["u"]),
        work=jnp.asarray(out["work"]),
        absolute_work=jnp.asarray(out["absolute_work"]),
        period=jnp.asarray(out["period"]),
        success=jnp.asarray(out["success"]),
        robot=robot_batched,
        num_steps=jnp.asarray(out["num_steps"]),
    )


# ----------------------------------------------------------------------------------------
# grid_sweep
# ----------------------------------------------------------------------------------------


def _resolve(names_to_paths: dict[str, int], name: str, valid: list[str]) -> str:
    if not isinstance(name, str):
        raise TypeError(f"grid keys must be parameter names (str), got {name!r}")
    if "." in name:
        if name in names_to_paths:
            return name
        raise ValueError(f"grid: unknown parameter {name!r}; valid names are {', '.join(valid)}")
    matches = [path for path in names_to_paths if path.rsplit(".", 1)[-1] == name]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise ValueError(f"grid: unknown parameter {name!r}; valid names are {', '.join(valid)}")
    raise ValueError(
        f"grid: parameter {name!r} is ambiguous ({', '.join(matches)}); use a dotted path. "
        f"Valid names are {', '.join(valid)}"
    )


def _replace(node, names: list[str], value):
    """`node` with the field at the path `names` replaced by `value`.

    Modules are rebuilt through their constructors (`dataclasses.replace`), so the new
    values are validated as at construction; a Module whose constructor does not take its
    fields by name is updated with `eqx.tree_at` instead.
    """
    name, rest = names[0], names[1:]
    child = getattr(node, name)
    new = value if not rest else _replace(child, rest, value)
    try:
        return dataclasses.replace(node, **{name: new})
    except TypeError:
        return eqx.tree_at(lambda n: getattr(n, name), node, new)


def _describe(value, swept: dict[str, str], path: str):
    """A JSON-able description of the fixed parameters, the swept ones labelled."""
    if path in swept:
        return swept[path]
    if isinstance(value, eqx.Module):
        out = {"type": type(value).__name__}
        for field in dataclasses.fields(value):
            out[field.name] = _describe(getattr(value, field.name), swept, f"{path}.{field.name}")
        return out
    if eqx.is_array(value) or isinstance(value, (int, float, np.number)):
        array = np.asarray(value)
        return array.item() if array.ndim == 0 else array.tolist()
    if value is None or isinstance(value, (bool, str)):
        return value
    return _stable_repr(value)


def grid_sweep(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    t1,
    grid: dict,
    *,
    ts=None,
    window=None,
    out: str | os.PathLike | None = None,
    **sweep_kwargs,
):
    r"""Sweep the Cartesian product of named parameter values; measures as an `xarray.Dataset`.

    **Arguments:**

    - `robot`, `gait`, `controller`: the fixed parameters (unbatched), as for `simulate`.
    - `t1`: the final time (s).
    - `grid`: `{name: values}`, each `values` a non-empty 1-d array. A name is a scalar
      field found anywhere in the robot, its friction law, the gait or the controller
      (`"amplitude"`, `"angular_frequency"`, `"phase_shift"`, `"cn"`, `"ct"`, `"kp"`,
      `"half_length"`, ...) or, where a field name is ambiguous, its dotted path
      (`"robot.friction.cn"`, `"gait.amplitude"`, `"controller.kp"`). When `half_length` or
      `mass` is swept and the robot's inertia is the default $J = ml^2/3$, the inertia
      follows the swept values.
    - `ts`: extra save times; the window's ends are always saved.
    - `window`: the averaging window (s) at the end of the rollout; defaults to the last
      half of $[t_0, t_1]$.
    - `out`: a path ending in `.nc` to save the Dataset to as netCDF (written atomically).
    - `sweep_kwargs`: passed to `sweep` (`t0`, `x0`, `solver`, `rtol`, `atol`, `max_steps`,
      `chunk_size`, `progress`, `checkpoint_dir`, `devices`, ...).

    **Returns:** an `xarray.Dataset` with one dimension per grid name (in the order given,
    with the values as coordinates) and the variables, over the window
    $[t_1 - \text{window}, t_1]$:

    - `average_forward_velocity`: CM displacement along the mean heading per time (m/s).
    - `average_speed`: CM distance per time (m/s).
    - `mean_power`: mean absolute actuator power $\int\sum_i|u_i\dot\phi_i|\,dt/T$ (W).
    - `cost_of_transport`: absolute actuator energy per weight and distance.
    - `final_x`, `final_y`: the CM position at $t_1$ (m).
    - `success`: whether the rollout reached $t_1$ (the measures of one that did not are NaN).

    Its `attrs` record `t0`, `t1`, the window, the tolerances, the solver and, as JSON,
    the fixed parameters.

    **Raises:** `ValueError` naming the parameter for an unknown or ambiguous name or bad
    values, or naming `window` or `out`.
    """
    import xarray as xr

    gait = as_gait(gait)
    if not isinstance(grid, dict) or not grid:
        raise ValueError("grid must be a non-empty dict {parameter name: values}")
    if out is not None and not os.fspath(out).endswith(".nc"):
        raise ValueError(f"out must be a path ending in .nc, got {os.fspath(out)!r}")
    t0 = sweep_kwargs.pop("t0", 0.0)
    t0, t1, _ = check_times(t0, t1, None)
    t0, t1 = float(t0), float(t1)
    window = 0.5 * (t1 - t0) if window is None else float(window)
    if not (0.0 < window <= t1 - t0):
        raise ValueError(f"window must be in (0, t1 - t0] = (0, {t1 - t0}], got {window}")
    t_start = t1 - window

    trees = (robot, gait, controller)
    leaves, _ = _leaves(trees)
    arrays = {leaf.path: leaf for leaf in leaves if leaf.is_array}
    scalar_paths = {p: leaf.natural_ndim for p, leaf in arrays.items() if leaf.natural_ndim == 0}
    short = sorted({p.rsplit(".", 1)[-1] for p in scalar_paths})
    valid = short + sorted(scalar_paths)
    for path, leaf in arrays.items():
        if leaf.value.ndim > leaf.natural_ndim:
            raise ValueError(
                f"grid_sweep takes unbatched parameters, but {path} has shape {leaf.value.shape}"
            )

    paths, coords = [], {}
    for name, values in grid.items():
        path = _resolve(scalar_paths, name, valid)
        if path in paths:
            raise ValueError(f"grid: parameter {name!r} ({path}) is given twice")
        values = np.asarray(values)
        if values.ndim != 1 or values.size == 0 or not np.issubdtype(values.dtype, np.number):
            raise ValueError(
                f"grid[{name!r}] must be a non-empty 1-d array of numbers, got shape {values.shape}"
            )
        paths.append(path)
        coords[name] = values
    sizes = tuple(v.size for v in coords.values())
    mesh = np.meshgrid(*coords.values(), indexing="ij")

    default_inertia = np.allclose(
        np.asarray(robot.inertia), np.asarray(robot.mass * robot.half_length**2 / 3), rtol=1e-6
    )
    follow_inertia = (
        default_inertia
        and "robot.inertia" not in paths
        and any(p in paths for p in ("robot.half_length", "robot.mass"))
    )
    for path, values in zip(paths, mesh, strict=True):
        root, *names = path.split(".")
        k = _ROOTS.index(root)
        value = values.reshape(-1).astype(arrays[path].value.dtype)
        trees = trees[:k] + (_replace(trees[k], names, value),) + trees[k + 1 :]
    if follow_inertia:
        r = trees[0]
        trees = (_replace(r, ["inertia"], r.mass * r.half_length**2 / 3),) + trees[1:]

    save = np.asarray([t_start, t1]) if ts is None else np.asarray(ts, dtype=float).ravel()
    save = np.unique(np.concatenate([save, [t_start, t1]]))
    trajectory = sweep(*trees, t1, ts=save, t0=t0, **sweep_kwargs)

    def measures(tr):
        return dict(
            average_forward_velocity=tr.average_forward_velocity(t_start=t_start, t_end=t1),
            average_speed=tr.average_speed(t_start, t1),
            mean_power=tr.mean_power(t_start, t1, absolute=True),
            cost_of_transport=tr.cost_of_transport(t_start, t1),
            final_x=tr.position[-1, 0],
            final_y=tr.position[-1, 1],
        )

    values = jax.vmap(measures)(trajectory)
    values["success"] = trajectory.success
    units = dict(
        average_forward_velocity=("m/s", "CM displacement along the mean heading per time"),
        average_speed=("m/s", "CM distance travelled per time"),
        mean_power=("W", "mean absolute actuator power"),
        cost_of_transport=("1", "absolute actuator energy / (N m g distance)"),
        final_x=("m", "CM x position at t1"),
        final_y=("m", "CM y position at t1"),
        success=("1", "whether the rollout reached t1 with a finite state"),
    )
    dims = tuple(coords)
    data_vars = {
        name: (
            dims,
            np.asarray(value).reshape(sizes),
            dict(units=units[name][0], long_name=units[name][1]),
        )
        for name, value in values.items()
    }
    options = {k: v for k, v in sweep_kwargs.items() if k in ("rtol", "atol", "max_steps")}
    solver = sweep_kwargs.get("solver") or default_solver(*trees[::2])
    labels = {path: "swept" for path in paths}
    if follow_inertia:
        labels["robot.inertia"] = "mass * half_length**2 / 3"
    attrs = dict(
        t0=t0,
        t1=t1,
        window=window,
        window_start=t_start,
        rtol=float(options.get("rtol", 1e-6)),
        atol=float(options.get("atol", 1e-8)),
        max_steps=int(options.get("max_steps") or DEFAULT_MAX_STEPS),
        solver=type(solver).__name__,
        grid_paths=json.dumps(dict(zip(dims, paths, strict=True))),
        inertia_follows_geometry=int(follow_inertia),
        parameters=json.dumps(
            {
                root: _describe(tree, labels, root)
                for root, tree in zip(_ROOTS, (robot, gait, controller), strict=True)
            }
        ),
    )
    dataset = xr.Dataset(
        data_vars, coords={name: (name, values) for name, values in coords.items()}, attrs=attrs
    )
    if out is not None:
        _write_netcdf(dataset, os.fspath(out))
    return dataset


def _write_netcdf(dataset, path: str) -> None:
    with atomic_path(path) as tmp:
        dataset.to_netcdf(tmp)
