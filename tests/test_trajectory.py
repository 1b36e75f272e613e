"""The figures of merit of one rollout over its steady window: `summary_metrics` agrees
with the `Trajectory` methods it gathers, and refuses a batch."""

import equinox as eqx
import jax
import numpy as np
import pytest
from helpers import short_rollout

import jaxsnake

N = 4
HALF_LENGTH = 0.07


@pytest.fixture(scope="module")
def rollout():
    return short_rollout(N, HALF_LENGTH)


def test_summary_metrics_refuse_a_batch(rollout):
    trajectory, _ = rollout
    batch = jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, trajectory)
    with pytest.raises(ValueError, match="one rollout"):
        jaxsnake.summary_metrics(batch)


def test_summary_metrics_agree_with_the_trajectory(rollout):
    trajectory, _ = rollout
    metrics = jaxsnake.summary_metrics(trajectory, periods=2.0)
    assert (metrics["t_start"], metrics["t_end"]) == (0.5, 2.5)
    np.testing.assert_allclose(
        metrics["average_forward_velocity"],
        float(trajectory.average_forward_velocity(periods=2)),
        rtol=1e-10,
    )
    ts, absolute_work = np.asarray(trajectory.ts), np.asarray(trajectory.absolute_work)
    energy = np.interp(2.5, ts, absolute_work) - np.interp(0.5, ts, absolute_work)
    np.testing.assert_allclose(metrics["actuator_energy"], energy, rtol=1e-10)
    np.testing.assert_allclose(metrics["mean_power"], energy / 2.0, rtol=1e-10)
    np.testing.assert_allclose(metrics["total_energy"], absolute_work[-1], rtol=1e-10)
    p = np.asarray(trajectory.position)
    distance = np.hypot(*(p[-1] - p[5]))
    np.testing.assert_allclose(
        metrics["cost_of_transport"], energy / (N * 1.0 * 9.81 * distance), rtol=1e-10
    )
    # A window longer than the rollout falls back to the whole rollout.
    whole = jaxsnake.summary_metrics(trajectory, periods=10.0)
    assert (whole["t_start"], whole["t_end"]) == (0.0, 2.5)
    assert "whole rollout" in whole["window"]
