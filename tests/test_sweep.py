"""Tests for `jaxsnake.sweep` and `jaxsnake.grid_sweep`.

Every batched result is checked against a Python loop of `jaxsnake.simulate` over the same
rollouts (the independent reference), and the chunked, resumed and sharded sweeps against
the plain one.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import jaxsnake as js

sweep_module = importlib.import_module("jaxsnake._sweep")
parameters = importlib.import_module("jaxsnake._parameters")
checkpoints = importlib.import_module("jaxsnake._checkpoints")

N = 3
T1 = 2.0
TS = np.linspace(0.0, T1, 5)
TOL = dict(rtol=1e-8, atol=1e-10)
AMPLITUDES = np.linspace(0.2, 0.6, 6)
FREQUENCIES = np.linspace(1.5, 3.0, 6)
CN = np.linspace(3.0, 8.0, 6)


def batched_problem():
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, jnp.asarray(CN)))
    gait = js.LateralUndulation(jnp.asarray(AMPLITUDES), jnp.asarray(FREQUENCIES), 0.5)
    controller = js.LinearisingPD(20.0, 5.0)
    return robot, gait, controller


def rollout(tree, b):
    """Rollout b of a batched tree of the six rollouts of `batched_problem`."""
    return jax.tree_util.tree_map(
        lambda a: a[b] if eqx.is_array(a) and a.ndim and a.shape[0] == len(CN) else a, tree
    )


@pytest.fixture(scope="module")
def simulate_jit():
    return eqx.filter_jit(
        lambda robot, gait, controller, t1, ts, **kw: js.simulate(
            robot, gait, controller, t1, ts=ts, **{**TOL, **kw}
        )
    )


@pytest.fixture(scope="module")
def reference(simulate_jit):
    """The loop of `simulate` over the six rollouts of `batched_problem`."""
    robot, gait, controller = batched_problem()
    return [simulate_jit(rollout(robot, b), rollout(gait, b), controller, T1, TS) for b in range(6)]


@pytest.fixture(scope="module", params=["per_rollout", "shared"])
def swept(request):
    return js.sweep(*batched_problem(), T1, ts=TS, engine=request.param, **TOL)


@pytest.fixture(scope="module")
def swept_chunked():
    return js.sweep(*batched_problem(), T1, ts=TS, chunk_size=4, **TOL)


def test_sweep_equals_loop_of_simulate(swept, reference):
    assert swept.x.shape == (6, len(TS), 2 * N + 4)
    assert swept.u.shape == (6, len(TS), N - 1)
    assert bool(jnp.all(swept.success))
    for b, single in enumerate(reference):
        np.testing.assert_allclose(swept.position[b], single.position, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(swept.x[b], single.x, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(swept.work[b], single.work, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(swept.period[b], single.period, rtol=1e-12)
    # The rollouts really differ (a sweep that ignored the batch would fail above, but
    # make the spread explicit), and the batched robot carries each rollout's cn.
    final_x = np.asarray(swept.position[:, -1, 0])
    assert np.all(np.diff(final_x) > 0)
    np.testing.assert_array_equal(swept.robot.friction.cn, CN)
    np.testing.assert_array_equal(swept.robot.half_length, np.full(6, 0.25))
    # Trajectory methods work per rollout on the batch.
    speeds = swept.average_speed(1.0, T1)
    for b, single in enumerate(reference):
        np.testing.assert_allclose(speeds[b], single.average_speed(1.0, T1), rtol=1e-5, atol=1e-8)


def test_batch_size_mismatch_names_both_leaves():
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, jnp.linspace(1.0, 2.0, 5)))
    gait = js.LateralUndulation(jnp.linspace(0.1, 0.3, 3), 2.0, 0.5)
    with pytest.raises(
        ValueError, match=r"gait\.amplitude has batch size 3 but robot\.friction\.cn has 5"
    ):
        js.sweep(robot, gait, js.LinearisingPD(20.0, 5.0), T1)
    gait = js.LateralUndulation(jnp.linspace(0.1, 0.3, 5), 2.0, 0.5)
    with pytest.raises(ValueError, match=r"x0 has batch size 4 but robot\.friction\.cn has 5"):
        js.sweep(robot, gait, js.LinearisingPD(20.0, 5.0), T1, x0=np.zeros((4, 2 * N + 4)))


def test_natural_ndim_from_field_metadata():
    # JointGait's amplitudes are naturally (N-1,): shape (3, N-1) is a batch of 3, and
    # a per-joint vector alone is not a batch.
    gait = js.JointGait(jnp.full((3, N - 1), 0.3), jnp.zeros((3, N - 1)), jnp.linspace(1.0, 2.0, 4))
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, 3.0))
    with pytest.raises(
        ValueError, match=r"gait\.angular_frequency has batch size 4 but gait\.amplitudes has 3"
    ):
        js.sweep(robot, gait, js.LinearisingPD(20.0, 5.0), T1)
    leaves, _ = parameters.parameter_leaves(
        (
            robot,
            js.JointGait(jnp.full(N - 1, 0.3), jnp.zeros(N - 1), 2.0),
            js.LinearisingPD(1.0, 1.0),
        )
    )
    batch, batched = parameters.batch_size(leaves, np.zeros(2 * N + 4), 2 * N + 4)
    assert batch == 1 and batched == set()


def test_bad_arguments():
    robot, gait, controller = batched_problem()
    with pytest.raises(ValueError, match="chunk_size"):
        js.sweep(robot, gait, controller, T1, chunk_size=0)
    with pytest.raises(ValueError, match="x0"):
        js.sweep(robot, gait, controller, T1, x0=np.zeros(2 * N + 3))
    with pytest.raises(TypeError, match="controller"):
        js.sweep(robot, gait, object(), T1)


def test_chunks_with_padding_equal_one_chunk(swept, swept_chunked):
    # 6 rollouts in chunks of 4: the second chunk is padded with a repeated rollout.
    assert swept_chunked.x.shape == swept.x.shape
    # Chunks of different rollouts take different shared steps: agreement to the global
    # accuracy of the tolerances, as for `simulate` in `test_sweep_equals_loop_of_simulate`.
    np.testing.assert_allclose(swept_chunked.x, swept.x, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(swept_chunked.work, swept.work, rtol=1e-5, atol=1e-7)
    # |u phi_dot| has kinks where a joint's power changes sign, and its quadrature is held
    # to 2e-3 of its final value (test_simulate.py), so two step sequences agree to twice that.
    np.testing.assert_allclose(
        swept_chunked.absolute_work, swept.absolute_work, atol=4e-3 * swept.absolute_work.max()
    )
    np.testing.assert_array_equal(swept_chunked.success, np.ones(6, bool))
    np.testing.assert_array_equal(swept_chunked.robot.friction.cn, CN)


def reference_rates(gait, t1):
    """`reference_rates` of a batched gait, its leaves broadcast as `sweep` does."""
    leaves, treedef = parameters.parameter_leaves((gait,))
    batch, batched = parameters.batch_size(leaves, np.zeros(2 * N + 4), 2 * N + 4)
    (broadcast,) = jax.tree_util.tree_unflatten(
        treedef, parameters.take_rollouts(leaves, batched, np.arange(batch))
    )
    return np.asarray(
        importlib.import_module("jaxsnake._timescales").reference_rates(broadcast, N - 1, 0.0, t1)
    )


def test_reference_rate_is_the_angular_frequency():
    # A sinusoid's RMS acceleration over its RMS speed is its angular frequency, whatever
    # its amplitude and phases: exactly over whole periods, to a few per cent over 2.9 and
    # 4.6 periods (the second and third); a gait that does not move has rate 0.
    omega = np.array([0.7, 2.0, 3.5])
    gait = js.LateralUndulation(jnp.asarray([0.1, 0.5, 0.3]), jnp.asarray(omega), 0.4)
    np.testing.assert_allclose(reference_rates(gait, 2 * np.pi / 0.7), omega, rtol=4e-2)
    joint = js.JointGait(
        jnp.asarray([[0.3, 0.2], [0.0, 0.0]]), jnp.zeros((2, N - 1)), jnp.asarray([1.5, 1.5])
    )
    np.testing.assert_allclose(reference_rates(joint, 2 * np.pi / 1.5), [1.5, 0.0], rtol=2e-2)


def shuffled_problem():
    """`batched_problem` with the frequencies out of order, so that grouping reorders."""
    robot, gait, controller = batched_problem()
    permutation = np.array([3, 0, 5, 1, 4, 2])
    gait = eqx.tree_at(lambda g: g.angular_frequency, gait, jnp.asarray(FREQUENCIES[permutation]))
    return (robot, gait, controller), permutation


def test_timescale_order_sorts_by_frequency():
    (robot, gait, controller), permutation = shuffled_problem()
    leaves, treedef = parameters.parameter_leaves((robot, gait, controller))
    batch, batched = parameters.batch_size(leaves, np.zeros(2 * N + 4), 2 * N + 4)
    order = sweep_module._timescale_order(leaves, treedef, batched, batch, N, 0.0, T1)
    np.testing.assert_array_equal(order, np.argsort(FREQUENCIES[permutation]))
    # Nothing of the gait batched (only the friction): the batch's own order.
    unswept = js.LateralUndulation(0.3, 2.0, 0.5)
    leaves, treedef = parameters.parameter_leaves((robot, unswept, controller))
    batch, batched = parameters.batch_size(leaves, np.zeros(2 * N + 4), 2 * N + 4)
    order = sweep_module._timescale_order(leaves, treedef, batched, batch, N, 0.0, T1)
    np.testing.assert_array_equal(order, np.arange(6))


@pytest.mark.parametrize("engine", ["per_rollout", "shared"])
def test_grouped_chunks_come_back_in_batch_order(simulate_jit, engine):
    # Chunks of 2 from a shuffled batch: each chunk holds two rollouts that are not
    # neighbours in the batch, and every rollout must still land in its own row.
    (robot, gait, controller), _ = shuffled_problem()
    grouped = js.sweep(robot, gait, controller, T1, ts=TS, chunk_size=2, engine=engine, **TOL)
    given = js.sweep(
        robot, gait, controller, T1, ts=TS, chunk_size=2, engine=engine,
        group_by_timescale=False, **TOL,
    )  # fmt: skip
    for b in range(6):
        single = simulate_jit(rollout(robot, b), rollout(gait, b), controller, T1, TS)
        np.testing.assert_allclose(grouped.x[b], single.x, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(given.x[b], single.x, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(grouped.robot.friction.cn, CN)
    np.testing.assert_allclose(grouped.robot.friction.cn, given.robot.friction.cn)
    with pytest.raises(TypeError, match="group_by_timescale"):
        js.sweep(robot, gait, controller, T1, group_by_timescale="yes")


def test_grouping_by_timescale_saves_shared_steps():
    # Slow and fast gaits alternate: in batch order every chunk of 2 pairs a slow gait with
    # a fast one and takes the fast one's steps; grouped, the slow pair shares slow steps.
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, 5.0))
    omega = jnp.asarray([0.5, 4.0, 0.5, 4.0])
    gait = js.LateralUndulation(0.4, omega, 0.5)
    controller = js.LinearisingPD(20.0, 5.0)
    options = dict(chunk_size=2, devices=jax.devices()[:1], **TOL)
    grouped = js.sweep(robot, gait, controller, 4.0, **options)
    given = js.sweep(robot, gait, controller, 4.0, group_by_timescale=False, **options)
    steps_grouped, steps_given = np.asarray(grouped.num_steps), np.asarray(given.num_steps)
    # Batch order: each chunk's rollouts share one count.
    assert steps_given[0] == steps_given[1] and steps_given[2] == steps_given[3]
    # Grouped: rollouts 0 and 2 share the slow chunk, 1 and 3 the fast one.
    assert steps_grouped[0] == steps_grouped[2] < steps_grouped[1] == steps_grouped[3]
    assert steps_grouped.sum() < steps_given.sum()
    np.testing.assert_allclose(grouped.x, given.x, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("engine", ["per_rollout", "shared"])
def test_failing_rollout_is_flagged_and_others_are_correct(reference, engine):
    # One rollout with a NaN friction coefficient (set past the constructor's check) cannot
    # be integrated. With the shared engine it stalls the chunk's shared step, so the chunk
    # is integrated again rollout by rollout; either way only that rollout is flagged.
    robot, gait, controller = batched_problem()
    cn = CN.copy()
    cn[3] = np.nan
    robot = eqx.tree_at(lambda r: r.friction.cn, robot, jnp.asarray(cn))
    with pytest.warns(RuntimeWarning, match="1 of 6 rollouts failed"):
        swept = js.sweep(robot, gait, controller, T1, ts=TS, max_steps=1000, engine=engine, **TOL)
    np.testing.assert_array_equal(swept.success, [True, True, True, False, True, True])
    assert np.all(np.isnan(swept.x[3])) and np.all(np.isnan(swept.work[3]))
    for b in (0, 1, 2, 4, 5):
        assert np.all(np.isfinite(swept.x[b]))
        np.testing.assert_allclose(swept.x[b], reference[b].x, rtol=1e-5, atol=1e-7)
    # Integrated on its own, each rollout took its own number of steps (in the shared-step
    # engine they would all report the chunk's one count), and the failing one stopped
    # within its budget instead of spinning through it.
    good = [0, 1, 2, 4, 5]
    steps = np.asarray(swept.num_steps)
    assert len(set(steps[good].tolist())) > 1
    assert steps[3] <= 1000


@pytest.mark.parametrize(
    "controller, solver, engine, separate",
    [
        (js.LinearisingPD(20.0, 5.0), None, "per_rollout", True),
        (js.LinearisingPD(20.0, 5.0), None, "shared", False),  # Tsit5: the chunk as one system
        (js.TorquePD(2.0, 0.2), None, "shared", False),  # Tsit5 at these gentle gains
        (js.TorquePD(2.0, 0.2), diffrax.Kvaerno5(), "shared", True),  # implicit: one by one
        (js.LinearisingPD(20.0, 5.0), diffrax.Kvaerno3(), "shared", True),
        (js.TorquePD(2.0, 0.2), diffrax.Dopri5(), "shared", False),
    ],
)
def test_engine_follows_the_solver(monkeypatch, controller, solver, engine, separate):
    calls = []

    def record(*args, **kwargs):
        calls.append((type(args[7].solver).__name__, args[-1]))
        raise RuntimeError("recorded")

    monkeypatch.setattr(sweep_module, "_solve_chunk", record)
    robot, gait, _ = batched_problem()
    with pytest.raises(RuntimeError, match="recorded"):
        js.sweep(robot, gait, controller, T1, solver=solver, engine=engine)
    expected = type(js.default_solver(robot, controller) if solver is None else solver).__name__
    assert calls == [(expected, separate)]


def test_interrupted_sweep_resumes(tmp_path, monkeypatch, swept_chunked):
    problem = batched_problem()
    original_write = checkpoints.write_chunk

    def write_then_interrupt(path, arrays):
        original_write(path, arrays)
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoints, "write_chunk", write_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        js.sweep(*problem, T1, ts=TS, chunk_size=4, checkpoint_dir=tmp_path, **TOL)
    files = sorted(tmp_path.rglob("*.npz"))
    assert [f.name for f in files] == ["chunk-000000.npz"]
    assert not list(tmp_path.rglob("*.tmp"))

    monkeypatch.setattr(checkpoints, "write_chunk", original_write)
    computed = []
    original_compute = sweep_module._compute_chunk

    def counting_compute(args, **kwargs):
        computed.append(args)
        return original_compute(args, **kwargs)

    monkeypatch.setattr(sweep_module, "_compute_chunk", counting_compute)
    resumed = js.sweep(*problem, T1, ts=TS, chunk_size=4, checkpoint_dir=tmp_path, **TOL)
    assert len(computed) == 1  # only the second chunk
    assert len(sorted(tmp_path.rglob("*.npz"))) == 2
    for name in ("x", "u", "work", "absolute_work", "success", "period"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(swept_chunked, name))

    # A sweep with other parameters does not reuse these chunks.
    def refuse(args, **kwargs):
        raise RuntimeError("computed")

    monkeypatch.setattr(sweep_module, "_compute_chunk", refuse)
    robot, gait, controller = problem
    other = eqx.tree_at(lambda g: g.amplitude, gait, gait.amplitude * 1.01)
    with pytest.raises(RuntimeError, match="computed"):
        js.sweep(robot, other, controller, T1, ts=TS, chunk_size=4, checkpoint_dir=tmp_path, **TOL)
    with pytest.raises(RuntimeError, match="computed"):
        js.sweep(*problem, T1, ts=TS, chunk_size=4, checkpoint_dir=tmp_path, rtol=1e-7, atol=1e-10)


SHARDED_SCRIPT = textwrap.dedent(
    """
    import importlib
    import sys

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxsnake as js

    assert jax.device_count() == 2, jax.devices()
    sys.path.insert(0, sys.argv[2])
    import test_sweep as t

    sweep_module = importlib.import_module("jaxsnake._sweep")
    seen = []
    solve = sweep_module._solve_chunk

    def spy(robot, gait, controller, x0, *args, **kwargs):
        out = solve(robot, gait, controller, x0, *args, **kwargs)
        seen.append((len(x0.sharding.device_set), out["x"].sharding.is_fully_replicated,
                     len(out["x"].sharding.device_set)))
        return out

    sweep_module._solve_chunk = spy
    # chunk_size=3 is rounded up to 4, a multiple of the 2 devices: two chunks of 4.
    sharded = js.sweep(*t.batched_problem(), t.T1, ts=t.TS, chunk_size=3, **t.TOL)
    assert seen == [(2, False, 2)] * 2, seen
    # An implicit solver (its chunks partitioned by XLA rather than by shard_map) against
    # the explicit default, rollout by rollout.
    import diffrax

    implicit = js.sweep(*t.batched_problem(), t.T1, ts=t.TS, chunk_size=3,
                        solver=diffrax.Kvaerno5(), **t.TOL)
    assert bool(implicit.success.all())
    np.testing.assert_allclose(implicit.x, sharded.x, rtol=1e-5, atol=1e-7)
    np.savez(sys.argv[1], x=sharded.x, work=sharded.work, success=sharded.success)
    """
)


def test_sharded_over_two_cpu_devices(tmp_path, swept_chunked):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    env["JAX_PLATFORMS"] = "cpu"
    out = tmp_path / "sharded.npz"
    here = os.path.dirname(os.path.abspath(__file__))
    result = subprocess.run(
        [sys.executable, "-c", SHARDED_SCRIPT, str(out), here],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    with np.load(out) as sharded:
        # The same chunks on one device: equal to solver tolerance (the split changes the
        # order of some floating-point operations, so the adaptive steps may differ).
        np.testing.assert_array_equal(sharded["success"], np.ones(6, bool))
        # Each device integrates its half of a chunk as its own system: agreement to the
        # global accuracy of the tolerances, as in test_chunks_with_padding_equal_one_chunk.
        np.testing.assert_allclose(sharded["x"], swept_chunked.x, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(sharded["work"], swept_chunked.work, rtol=1e-5, atol=1e-7)


@pytest.fixture(scope="module")
def grid_dataset(tmp_path_factory):
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, 3.0))
    gait = js.LateralUndulation(0.3, 2.0, 0.5)
    controller = js.LinearisingPD(20.0, 5.0)
    grid = {"amplitude": [0.2, 0.5], "robot.friction.cn": [3.0, 5.0, 8.0]}
    out = tmp_path_factory.mktemp("grid") / "grid.nc"
    dataset = js.grid_sweep(robot, gait, controller, T1, grid, ts=TS, out=out, **TOL)
    return dataset, (robot, gait, controller), out


def test_grid_sweep_matches_sweep(grid_dataset, simulate_jit):
    dataset, (robot, gait, controller), _ = grid_dataset
    assert dict(dataset.sizes) == {"amplitude": 2, "robot.friction.cn": 3}
    np.testing.assert_array_equal(dataset["amplitude"], [0.2, 0.5])
    np.testing.assert_array_equal(dataset["robot.friction.cn"], [3.0, 5.0, 8.0])
    for name in (
        "average_forward_velocity",
        "average_speed",
        "mean_power",
        "cost_of_transport",
        "final_x",
        "final_y",
        "success",
    ):
        assert dataset[name].dims == ("amplitude", "robot.friction.cn")
    assert bool(dataset["success"].all())
    assert dataset.attrs["t1"] == T1 and dataset.attrs["window"] == T1 / 2
    assert dataset.attrs["rtol"] == TOL["rtol"]
    fixed = json.loads(dataset.attrs["parameters"])
    assert fixed["gait"]["amplitude"] == "swept" and fixed["gait"]["angular_frequency"] == 2.0
    assert fixed["robot"]["friction"]["cn"] == "swept" and fixed["robot"]["friction"]["ct"] == 0.5
    for i, amplitude in enumerate([0.2, 0.5]):
        for j, cn in enumerate([3.0, 5.0, 8.0]):
            r = eqx.tree_at(lambda r: r.friction.cn, robot, jnp.asarray(cn))
            # Leaves typed as in `reference`, so that the compiled simulate is reused.
            g = js.LateralUndulation(jnp.asarray(amplitude), jnp.asarray(2.0), 0.5)
            single = simulate_jit(r, g, controller, T1, TS)
            point = dataset.isel(amplitude=i, **{"robot.friction.cn": j})
            np.testing.assert_allclose(
                point["final_x"], single.position[-1, 0], rtol=1e-5, atol=1e-7
            )
            np.testing.assert_allclose(
                point["final_y"], single.position[-1, 1], rtol=1e-5, atol=1e-7
            )
            np.testing.assert_allclose(
                point["average_forward_velocity"],
                single.average_forward_velocity(periods=1.0 / np.pi),
                rtol=1e-5,
                atol=1e-8,
            )
            # Mean power and cost of transport integrate |u_i phi_dot_i|, whose kinks the
            # adaptive steps of a batch and of a single rollout resolve differently: a
            # quadrature held to 2e-3 of the absolute work (as in the chunking test).
            tolerance = 4e-3 * float(single.absolute_work[-1]) / (T1 - 1.0)
            np.testing.assert_allclose(
                point["mean_power"], single.mean_power(1.0, T1), rtol=0, atol=tolerance
            )
            np.testing.assert_allclose(
                point["cost_of_transport"],
                single.cost_of_transport(1.0, T1),
                rtol=4e-3 * float(single.absolute_work[-1] / single.actuator_energy(1.0, T1)),
            )
    # Forward progress grows with amplitude for this gait and friction.
    assert np.all(
        dataset["average_forward_velocity"].values[1]
        > dataset["average_forward_velocity"].values[0]
    )


def test_grid_sweep_netcdf_roundtrip(grid_dataset):
    dataset, _, out = grid_dataset
    assert out.exists()
    assert not [p for p in out.parent.iterdir() if p.name != out.name]
    with xr.open_dataset(out) as loaded:
        loaded = loaded.load()
    for name in dataset.data_vars:
        np.testing.assert_array_equal(loaded[name].values, dataset[name].values)
    assert loaded.attrs["parameters"] == dataset.attrs["parameters"]
    np.testing.assert_array_equal(loaded["amplitude"], dataset["amplitude"])


def test_grid_names_are_checked():
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, 3.0))
    gait = js.HeadingControl(js.LateralUndulation(0.3, 2.0, 0.5), 0.5, 0.0)
    controller = js.LinearisingPD(20.0, 5.0)
    with pytest.raises(ValueError, match=r"unknown parameter 'stiffness'.*amplitude.*kp"):
        js.grid_sweep(robot, gait, controller, T1, {"stiffness": [1.0]})
    with pytest.raises(ValueError, match=r"unknown parameter 'gait\.kp'"):
        js.grid_sweep(robot, gait, controller, T1, {"gait.kp": [1.0]})
    with pytest.raises(ValueError, match=r"grid\['amplitude'\]"):
        js.grid_sweep(robot, gait, controller, T1, {"amplitude": [[0.1, 0.2]]})
    with pytest.raises(ValueError, match="amplitude"):  # validated like the constructor
        js.grid_sweep(robot, gait, controller, T1, {"amplitude": [-0.1, 0.2]})
    with pytest.raises(ValueError, match="window"):
        js.grid_sweep(robot, gait, controller, T1, {"amplitude": [0.1]}, window=3.0)
    with pytest.raises(ValueError, match="out"):
        js.grid_sweep(robot, gait, controller, T1, {"amplitude": [0.1]}, out="grid.csv")
    leaves, _ = parameters.parameter_leaves((robot, gait, js.TorquePD(1.0, 0.1, max_torque=2.0)))
    assert {leaf.path for leaf in leaves} == {
        "robot.half_length",
        "robot.mass",
        "robot.inertia",
        "robot.friction.ct",
        "robot.friction.cn",
        "gait.gait.amplitude",
        "gait.gait.angular_frequency",
        "gait.gait.phase_shift",
        "gait.gait.offset",
        "gait.gain",
        "gait.heading",
        "controller.kp",
        "controller.kd",
        "controller.max_torque",
    }
    # Steering a steered gait: "gain" is then a field of two gaits.
    double = js.HeadingControl(gait, 0.5, 0.0)
    with pytest.raises(ValueError, match=r"'gain' is ambiguous \(gait\.gait\.gain, gait\.gain\)"):
        js.grid_sweep(robot, double, controller, T1, {"gain": [0.1]})


def test_grid_half_length_moves_the_default_inertia(monkeypatch):
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, 3.0))
    seen = {}

    def capture(robot, gait, controller, t1, **kwargs):
        seen["robot"] = robot
        raise RuntimeError("captured")

    monkeypatch.setattr(importlib.import_module("jaxsnake._grid_sweep"), "sweep", capture)
    with pytest.raises(RuntimeError, match="captured"):
        js.grid_sweep(
            robot,
            js.LateralUndulation(0.3, 2.0, 0.5),
            js.LinearisingPD(20.0, 5.0),
            T1,
            {"half_length": [0.1, 0.2]},
        )
    np.testing.assert_allclose(seen["robot"].half_length, [0.1, 0.2])
    np.testing.assert_allclose(seen["robot"].inertia, 1.3 * np.asarray([0.1, 0.2]) ** 2 / 3)
