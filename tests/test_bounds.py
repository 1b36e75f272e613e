"""The bounds on a gait's leaves: the reparameterisation keeps them exactly, and the leaves
are named by their paths within the gait.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_close

import jaxsnake as js
from jaxsnake._optimise import gait_leaf_names
from jaxsnake._optimise.bounds import _from_unconstrained, _make_spec, _to_unconstrained


def test_vector_leaves_take_scalar_bounds_exactly():
    gait = js.JointGait(np.linspace(0.1, 0.7, 5), np.linspace(0.0, 2.0, 5), 2.0, np.zeros(5))
    bounds = {"amplitudes": (0.0, 1.2), "angular_frequency": (0.5, 4.0), "offsets": None}
    spec, values = _make_spec(gait, bounds)
    assert spec.modes == ("bounded", "free", "bounded", "frozen")
    frozen = [values[3]]
    z = _to_unconstrained(spec, values)
    back = _from_unconstrained(spec, z, frozen)
    for a, b in zip(back, values, strict=True):
        assert_close(a, b, rtol=1e-12, atol=1e-12)
    # any unconstrained value, however extreme, maps inside the bounds
    for scale in (-1e3, -30.0, 0.0, 30.0, 1e3):
        leaves = _from_unconstrained(spec, [scale * np.ones_like(a) for a in z], frozen)
        amplitudes, _, omega, _ = (np.asarray(a) for a in leaves)
        assert amplitudes.shape == (5,)
        assert np.all((amplitudes >= 0.0) & (amplitudes <= 1.2))
        assert 0.5 <= omega <= 4.0
    assert (
        np.asarray(_from_unconstrained(spec, [1e3 * np.ones_like(a) for a in z], frozen)[0])[0]
        == 1.2
    )
    with pytest.raises(ValueError, match="amplitudes"):
        _make_spec(gait, {"amplitudes": (0.2, 1.2)})


def test_gait_leaves_are_named_by_their_path_within_the_gait():
    lateral = js.LateralUndulation(0.4, 2.0, 0.6, 0.0)
    assert gait_leaf_names(lateral) == ("amplitude", "angular_frequency", "phase_shift", "offset")
    steered = js.HeadingControl(lateral, gain=1.0, heading=0.0)
    assert gait_leaf_names(steered)[:4] == (
        "gait.amplitude",
        "gait.angular_frequency",
        "gait.phase_shift",
        "gait.offset",
    )
    joint = js.JointGait.from_lateral_undulation(lateral, 3)
    assert gait_leaf_names(joint) == ("amplitudes", "phases", "angular_frequency", "offsets")
