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
  rollout engine: one adaptive step for the whole chunk, accepted only
  when every rollout's own error norm is within tolerance, so the chunk runs as dense
  array arithmetic. With `engine="per_rollout"` every rollout of a chunk has its own
  adaptive steps, integrated side by side under `jax.vmap`; Diffrax's implicit solvers
  (`diffrax.Kvaerno5`) always work this way, so that the Newton iterations see B small
  Jacobians rather than one dense $(BD)^2$ one. jaxsnake's own schemes for the stiff and
  nonsmooth cases (`ClosedLoopRosenbrock`, `MoreauTimeStepping`) solve rollout by rollout
  inside one shared step, so they run on the shared engine.
- **Order.** With the shared engine a chunk's step is the smallest its rollouts need, and
  with the per-rollout engine a chunk runs until its slowest rollout is done, so the
  rollouts are grouped before they are cut into chunks: sorted by how fast their gait
  references move (the RMS of $\ddot\phi_{\mathrm{ref}}$ over the RMS of
  $\dot\phi_{\mathrm{ref}}$ over $[t_0, t_1]$, the angular frequency for a sinusoidal
  gait), so that slow gaits share steps with slow gaits. The `Trajectory` comes back in
  the batch's own order (`benchmarks/results/throughput.md` measures the steps this
  saves). `group_by_timescale=False` keeps the batch order.
- **Failures.** A rollout that does not reach `t1` with a finite state poisons the
  shared step of its whole chunk, so with the shared engine a chunk with a failure is
  integrated again rollout by rollout. Only the rollouts that fail on their own are
  flagged: their `Trajectory.success` is False, their states, torques and energies are NaN, and a
  `RuntimeWarning` says how many failed. No value is silently NaN.
- **Resuming.** With `checkpoint_dir`, every finished chunk is written to disk
  atomically under a key hashed from everything that determines the result (the leaves'
  values and the structure of robot, gait and controller, the initial states, the times,
  the tolerances, the solver and the chunk size). An interrupted sweep (Ctrl-C, a job time
  limit, a killed process) that is started again with the same arguments loads the
  finished chunks and computes only the rest, with the same result as a sweep that was
  never interrupted. Every chunk file carries the sweep's key and a SHA-256 checksum of
  its arrays; a file that is unreadable (truncated, overwritten), fails its checksum,
  has the wrong shapes or belongs to another sweep is named in one `RuntimeWarning`,
  computed again and rewritten.
- **Devices.** Each chunk is sharded over a one-dimensional `jax.sharding.Mesh` of all
  devices (or of `devices`) along the batch axis, with the chunk size rounded up to a
  multiple of the device count. Under `jax.shard_map` every device integrates its share
  of the rollouts as a system of its own, so the devices never wait for each other
  within a chunk. On a CPU, make one XLA host device per core and keep each on one thread,
  before JAX is imported: `XLA_FLAGS="--xla_force_host_platform_device_count=<cores>
  --xla_cpu_multi_thread_eigen=false"` (`benchmarks/results/throughput.md` compares this
  with one device).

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

`jaxsnake.grid_sweep` runs the Cartesian product of named parameter values on top of
`sweep` and returns an `xarray.Dataset`.
"""

from __future__ import annotations

import math
import os
import warnings
from typing import Unpack

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _checkpoints
from ._checkpoints import OUTPUTS
from ._checks import as_count, check_finite
from ._engine import (
    as_initial_states,
    check_controller,
    check_robot,
    check_times,
    integrate,
    integrate_single,
)
from ._files import remove_stale_temporaries
from ._memory import check_rollouts_fit
from ._parameters import batch_size, parameter_leaves, take_rollouts
from ._simulate import default_chunk_size
from ._solve_options import SolveOptions, SolveShortcuts, resolve_options
from ._solvers.base import DEFAULT_CHUNK_SIZE
from ._timescales import rate_order, reference_rates
from ._trajectory import Trajectory
from .control import AbstractController
from .gaits import as_gait
from .robot import SnakeRobot

__all__ = ["sweep", "DEFAULT_CHUNK_SIZE"]


# ----------------------------------------------------------------------------------------
# The order of the rollouts
# ----------------------------------------------------------------------------------------


def _timescale_order(leaves, treedef, batched, batch: int, n_links: int, t0, t1) -> np.ndarray:
    """The batch's rollouts sorted by their gait references' rate (stable: ties keep
    their order); the identity when no leaf of the gait is batched."""
    if not any(path.startswith("gait.") for path in batched):
        return np.arange(batch)
    gait = jax.tree_util.tree_unflatten(treedef, take_rollouts(leaves, batched, np.arange(batch)))[
        1
    ]
    order = rate_order(np.asarray(reference_rates(gait, n_links - 1, t0, t1)))
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        order = np.asarray(multihost_utils.broadcast_one_to_all(order))
    return order


# ----------------------------------------------------------------------------------------
# The compiled chunk
# ----------------------------------------------------------------------------------------


@eqx.filter_jit
def _solve_chunk(
    robot, gait, controller, x0, t0, t1, ts, options: SolveOptions, separate: bool,
    *, mesh: Mesh | None = None,
):  # fmt: skip
    """One chunk's outputs; with `separate`, every rollout has its own adaptive steps.

    With a `mesh` of several devices, every device integrates its own slice of the chunk
    as a system of its own (`jax.shard_map`): the devices' solver loops then run without
    waiting for each other at every step, as one loop partitioned over them would. An
    implicit solver's linear solves (lineax) do not trace inside `shard_map` in this JAX
    version ("pytree does not match out_structure"), so its chunks are partitioned by
    XLA instead, as one loop.
    """
    if mesh is not None and mesh.size > 1 and not options.is_implicit:
        arrays, static = eqx.partition((robot, gait, controller, x0), eqx.is_array)
        times = (t0, t1, ts)

        def local(arrays, times):
            robot, gait, controller, x0 = eqx.combine(arrays, static)
            return _solve_local(robot, gait, controller, x0, *times, options, separate)

        replicated = jax.tree_util.tree_map(lambda _: PartitionSpec(), times)
        return jax.shard_map(
            local,
            mesh=mesh,
            in_specs=(PartitionSpec("batch"), replicated),
            out_specs=PartitionSpec("batch"),
            check_vma=False,
        )(arrays, times)
    return _solve_local(robot, gait, controller, x0, t0, t1, ts, options, separate)


def _solve_local(robot, gait, controller, x0, t0, t1, ts, options, separate):
    if separate:

        def one(robot, gait, controller, x0):
            return integrate_single(robot, gait, controller, x0, t0, t1, ts, options, throw=False)

        mapped = eqx.if_array(0)
        trajectory = eqx.filter_vmap(one, in_axes=(mapped, mapped, mapped, 0))(
            robot, gait, controller, x0
        )
    else:
        trajectory = integrate(robot, gait, controller, x0, t0, t1, ts, options, throw=False)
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
        contact_impulse=nan_unless_ok(trajectory.contact_impulse),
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


def _compute_chunk(
    args, *, separate: bool, fallback: bool, mesh: Mesh | None = None
) -> dict[str, np.ndarray]:
    """Integrate one chunk; if the shared step failed, integrate it again rollout by rollout."""
    out = _to_host(_solve_chunk(*args, separate, mesh=mesh))
    if fallback and not separate and not out["success"].all():
        out = _to_host(_solve_chunk(*args, True, mesh=mesh))
    return out


def _finished_chunks(directory: str, key: str, shapes: list[dict]) -> list[dict | None]:
    """The chunks of the sweep `key` already in `directory` (None for each one to compute).

    One `RuntimeWarning` names every chunk file that is there but cannot be trusted
    (unreadable, failing its checksum, of another sweep, of the wrong shapes): it is
    computed again and rewritten. With several processes, a chunk that any of them lacks
    is computed by all of them, since every chunk is computed by the whole mesh.
    """
    pieces, unusable = [], []
    for index, chunk_shapes in enumerate(shapes):
        path = _checkpoints.chunk_path(directory, index)
        arrays, problem = _checkpoints.read_chunk(path, key, chunk_shapes)
        pieces.append(arrays)
        if problem is not None:
            unusable.append(f"{path} ({problem})")
    if unusable:
        warnings.warn(
            f"sweep: {len(unusable)} checkpoint file(s) cannot be used and are recomputed: "
            + "; ".join(unusable),
            RuntimeWarning,
            stacklevel=3,
        )
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        missing = np.array([arrays is None for arrays in pieces], np.int32)
        missing = np.asarray(multihost_utils.process_allgather(missing)).any(axis=0)
        pieces = [
            None if lacking else arrays for arrays, lacking in zip(pieces, missing, strict=True)
        ]
    return pieces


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
    options: SolveOptions | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    checkpoint_dir: str | os.PathLike | None = None,
    devices=None,
    engine: str = "shared",
    group_by_timescale: bool = True,
    **shortcuts: Unpack[SolveShortcuts],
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
    - `options`, `solver`, `rtol`, `atol`, `max_steps`, `adjoint`, `dt0`: how each chunk
      is integrated, a `SolveOptions` or its fields as shortcuts (not both), as for
      `simulate`. An implicit solver (`diffrax.AbstractImplicitSolver`) integrates each
      rollout separately, an explicit one the whole chunk as one system; the tolerances
      are met by every rollout; the adjoint matters only when the sweep is differentiated.
    - `chunk_size`: rollouts integrated at once (default 128 per device, 32 under
      `MoreauTimeStepping`, and never more than B), rounded up to a multiple of the device count. It bounds memory; on a GPU a
      larger chunk (thousands) keeps the device busy.
    - `progress`: show a `tqdm` progress bar over the chunks.
    - `checkpoint_dir`: a folder to keep finished chunks in, so that an interrupted sweep
      resumes where it stopped when run again with the same arguments. A gait given as a
      Python function enters the key by its name only: after changing its code, use a
      fresh folder.
    - `devices`: the devices to shard each chunk over; defaults to `jax.devices()`.
    - `engine`: `"shared"` (the default) integrates a chunk as one system with one adaptive
      step that every rollout's error norm must accept: it takes as many steps as the
      union of the rollouts' hardest moments, but avoids the masking of a vmapped while
      loop. `"per_rollout"` gives every rollout its own adaptive steps, integrated side by
      side under `jax.vmap`. `benchmarks/results/throughput.md` compares the two: the
      shared engine takes a few more steps than a rollout alone but costs much less.
      Implicit solvers always integrate rollouts separately.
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
    check_robot(robot)
    gait = as_gait(gait)
    check_controller(controller)
    t0, t1, ts = check_times(t0, t1, ts)
    t0, t1, ts = np.asarray(t0), np.asarray(t1), np.asarray(ts)
    state_size = robot.state_size
    x0 = np.zeros(state_size, ts.dtype) if x0 is None else np.asarray(as_initial_states(robot, x0))
    check_finite("x0", x0)
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be True or False, got {progress!r}")
    if checkpoint_dir is not None and (
        not isinstance(checkpoint_dir, (str, os.PathLike)) or not os.fspath(checkpoint_dir)
    ):
        raise TypeError(f"checkpoint_dir must be None or a folder's path, got {checkpoint_dir!r}")
    options = resolve_options(robot, controller, options, horizon=(t0, t1), **shortcuts)
    try:
        devices = list(jax.devices() if devices is None else devices)
    except TypeError:
        raise TypeError(f"devices must be a sequence of JAX devices, got {devices!r}") from None
    if not devices:
        raise ValueError("devices must name at least one device")
    if not all(isinstance(device, jax.Device) for device in devices):
        raise TypeError(f"devices must be JAX devices (from jax.devices()), got {devices!r}")
    chunk_size = (
        default_chunk_size(options.solver) * len(devices)
        if chunk_size is None
        else as_count("chunk_size", chunk_size)
    )

    trees = (robot, gait, controller)
    leaves, treedef = parameter_leaves(trees)
    batch, batched = batch_size(leaves, x0, state_size)
    check_rollouts_fit(robot, ts.shape[0], batch, min(int(chunk_size), batch), ts.dtype.itemsize)
    if x0.ndim == 1:
        x0 = np.broadcast_to(x0, (batch, state_size))

    n_devices = len(devices)
    chunk = math.ceil(min(int(chunk_size), batch) / n_devices) * n_devices
    n_chunks = math.ceil(batch / chunk)
    if not isinstance(engine, str) or engine not in ("per_rollout", "shared"):
        raise ValueError(f"engine must be 'per_rollout' or 'shared', got {engine!r}")
    separate = engine == "per_rollout" or options.is_implicit
    if not isinstance(group_by_timescale, bool):
        raise TypeError(f"group_by_timescale must be True or False, got {group_by_timescale!r}")
    # The rollouts in the order they are integrated: chunk i holds order[i*chunk:(i+1)*chunk].
    order = (
        _timescale_order(leaves, treedef, batched, batch, robot.n_links, t0, t1)
        if group_by_timescale and batch > chunk // n_devices
        else np.arange(batch)
    )
    sharding = NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))

    directory = key = None
    if checkpoint_dir is not None:
        key = _checkpoints.sweep_key(
            leaves,
            treedef,
            dict(
                x0=np.ascontiguousarray(x0),
                t0=t0,
                t1=t1,
                ts=ts,
                rtol=float(options.rtol),
                atol=float(options.atol),
                solver=options.solver,
                max_steps=options.max_steps,
                adjoint=options.adjoint,
                dt0=None if options.dt0 is None else float(options.dt0),
                chunk=chunk,
                batch=batch,
                separate=separate,
                order=order,
            ),
        )
        directory = os.path.join(os.fspath(checkpoint_dir), f"sweep-{key}")
        os.makedirs(directory, exist_ok=True)
        # A write of this host's killed by the last run left its temporary file behind.
        remove_stale_temporaries(directory)

    n_save = ts.shape[0]
    n_obstacles = 0 if robot.environment is None else robot.environment.n_obstacles
    shapes = lambda n: dict(
        x=(n, n_save, state_size),
        u=(n, n_save, robot.n_links - 1),
        work=(n, n_save),
        absolute_work=(n, n_save),
        period=(n,),
        success=(n,),
        num_steps=(n,),
        contact_impulse=(n, n_save, robot.n_links, n_obstacles, 2),
    )

    from tqdm.auto import tqdm

    n_valid = lambda index: min(chunk, batch - index * chunk)
    pieces = [None] * n_chunks
    if directory is not None:
        pieces = _finished_chunks(directory, key, [shapes(n_valid(i)) for i in range(n_chunks)])
    with tqdm(total=n_chunks, desc="sweep", unit="chunk", disable=not progress) as bar:
        for index in range(n_chunks):
            if pieces[index] is None:
                start = index * chunk
                rows = order[np.minimum(np.arange(start, start + chunk), batch - 1)]
                parts = jax.tree_util.tree_unflatten(treedef, take_rollouts(leaves, batched, rows))
                args = _place((*parts, x0[rows]), sharding) + (t0, t1, ts, options)
                out = _compute_chunk(args, separate=separate, fallback=True, mesh=sharding.mesh)
                pieces[index] = {name: out[name][: n_valid(index)] for name in OUTPUTS}
                if directory is not None:
                    path = _checkpoints.chunk_path(directory, index)
                    _checkpoints.write_chunk(path, _checkpoints.seal(pieces[index], key))
            bar.update(1)

    # Back from the order of integration to the batch's own order.
    position = np.argsort(order)
    out = {name: np.concatenate([p[name] for p in pieces])[position] for name in OUTPUTS}
    n_failed = int(batch - out["success"].sum())
    if n_failed:
        warnings.warn(
            f"sweep: {n_failed} of {batch} rollouts failed (step budget exhausted, a "
            "non-finite state, or a solver step that did not converge); their "
            "Trajectory.success is False and their states are NaN",
            RuntimeWarning,
            stacklevel=2,
        )
    everything = take_rollouts(leaves, batched, np.arange(batch))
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
        contact_impulse=jnp.asarray(out["contact_impulse"]),
    )
