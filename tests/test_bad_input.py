"""A generated corpus of bad input: every public constructor, `simulate`, `sweep` and the
loading of configurations refuse it with a `ValueError` or `TypeError` (`ConfigError`, a
ValueError, for configurations) whose message names the parameter, never with another
exception, a crash or a silent NaN.

The bad values are drawn by Hypothesis: wrong types (strings, None, booleans, lists,
tables, objects), NaN and ±inf, zero and negative values where they are impossible,
wrong shapes, mismatched batch sizes and huge numbers (1e300, 10**30). A huge number that
is still a valid value of its parameter (a mass of 1e300 kg) may be accepted, and then
everything built from it must be finite. The examples are derandomised, so every run
tries the same cases; the number tried is printed at the end of the run.

`simulate` and `sweep` must refuse bad arguments before any solve starts: the tests run
them with the solve replaced by a function that fails the test (`no_solve`). Arguments
that are valid but huge (a horizon of 1e300 s) would start a solve and are left out on
purpose.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import importlib
import inspect
import math

import diffrax
import equinox as eqx
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BAD_INPUTS_TRIED
from hypothesis import given, settings

import jaxsnake as js
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake._schema import config_models

# Derandomised, so that CI tries the same cases on every run, and without an example
# database, so that nothing is written into the repository.
CHEAP = settings(max_examples=60, deadline=None, derandomize=True, database=None)
FEW = settings(max_examples=25, deadline=None, derandomize=True, database=None)

TRIED: collections.Counter = collections.Counter()


@pytest.fixture(scope="module", autouse=True)
def report_cases_tried(request):
    """Hand how many generated cases the corpus tried to the run's summary
    (`conftest.pytest_terminal_summary`), once the module has run; under pytest-xdist,
    through the worker's output to the controller."""
    yield
    config = request.config
    if hasattr(config, "workeroutput"):  # an xdist worker
        config.workeroutput["bad_inputs_tried"] = dict(TRIED)
    else:
        config.stash[BAD_INPUTS_TRIED].update(TRIED)


def refused(build, *names: str, error=(ValueError, TypeError)) -> None:
    """`build()` raises one of `error` (nothing else) whose message names every one of `names`."""
    with pytest.raises(error) as info:
        build()
    message = str(info.value)
    for name in names:
        assert name in message, f"{type(info.value).__name__} does not name {name!r}: {message}"


def refused_or_finite(build, name: str) -> None:
    """`build()` either refuses naming `name`, or returns something whose numbers are all
    finite: a huge value may be valid, but must not become inf or NaN."""
    try:
        built = build()
    except (ValueError, TypeError) as error:
        assert name in str(error), f"{type(error).__name__} does not name {name!r}: {error}"
        return
    assert_all_finite(built)


def assert_all_finite(tree) -> None:
    for leaf in jax.tree_util.tree_leaves(tree):
        if eqx.is_array(leaf) or isinstance(leaf, (float, np.floating)):
            assert np.all(np.isfinite(np.asarray(leaf))), tree
    for node in jax.tree_util.tree_leaves(tree, is_leaf=lambda x: isinstance(x, eqx.Module)):
        if isinstance(node, eqx.Module):  # static fields (times, penalty settings)
            for field in dataclasses.fields(node):
                value = getattr(node, field.name, None)
                if isinstance(value, float):
                    assert math.isfinite(value), (field.name, value)


# ----------------------------------------------------------------------------------------
# The bad values
# ----------------------------------------------------------------------------------------

_OBJECTS = st.sampled_from([object(), js.ViscousFriction(1.0, 1.0), int, print, Ellipsis])
NOT_A_NUMBER = st.one_of(
    st.text(max_size=4),  # "", "abc", "1.5"
    st.binary(min_size=1, max_size=3),
    st.none(),
    st.booleans(),
    st.lists(st.booleans(), min_size=1, max_size=3),
    st.lists(st.text(min_size=1, max_size=2), min_size=1, max_size=3),
    st.dictionaries(st.text(max_size=2), st.floats(0, 1), max_size=2),
    st.complex_numbers(allow_nan=False, allow_infinity=False, max_magnitude=10),
    st.just([[1.0], [2.0, 3.0]]),  # ragged
    _OBJECTS,
)
NON_FINITE = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf, np.float32("nan")])
NEGATIVE = st.one_of(
    st.floats(max_value=-1e-12, allow_nan=False, allow_infinity=False),
    st.integers(max_value=-1),
    st.just(-5e-324),
)
ZERO = st.sampled_from([0, 0.0, -0.0, np.float32(0.0)])
HUGE = st.one_of(
    st.floats(min_value=1e250, max_value=1.7e308),
    st.floats(min_value=-1.7e308, max_value=-1e250),
    st.integers(min_value=2**64, max_value=10**40),
    st.sampled_from([1e300, 10**30, -(10**30), 10**400]),
)
VALID = st.floats(0.5, 2.0)


def one_bad_entry(bad):
    """Arrays of valid entries with one bad entry among them, as lists or NumPy arrays."""
    arrays = st.tuples(st.lists(VALID, max_size=2), bad, st.lists(VALID, max_size=2))
    as_list = arrays.map(lambda t: [*t[0], t[1], *t[2]])
    return st.one_of(as_list, as_list.map(np.asarray))


def impossible(domain: str):
    """Numbers outside a domain: "positive", "nonnegative" or "finite" (any finite real)."""
    bad = [NON_FINITE]
    if domain in ("positive", "nonnegative"):
        bad.append(NEGATIVE)
    if domain == "positive":
        bad.append(ZERO)
    scalars = st.one_of(*bad)
    return st.one_of(scalars, one_bad_entry(scalars), st.just(np.zeros((0,))))


def bad_value(domain: str, optional: bool = False):
    """Every kind of bad value for an array parameter of `domain`; None is fine if `optional`."""
    wrong_types = NOT_A_NUMBER.filter(lambda v: v is not None) if optional else NOT_A_NUMBER
    return st.one_of(wrong_types, impossible(domain))


def bad_count(minimum: int, optional: bool = False):
    """Bad values for an integer count of at least `minimum`."""
    wrong_types = NOT_A_NUMBER.filter(lambda v: v is not None) if optional else NOT_A_NUMBER
    return st.one_of(
        wrong_types,
        NON_FINITE,
        st.integers(max_value=minimum - 1),
        st.floats(0.01, 1e6).filter(lambda v: not v.is_integer()),
        st.integers(min_value=2**64, max_value=10**40),
        st.sampled_from([1e300, 10**30, [3], np.array([3, 4])]),
    )


def bad_time():
    """Bad values for a time (s) of an objective or constraint window: finite and >= 0."""
    return st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, st.just([1.0, 2.0]))


def bad_times():
    """Bad values for a sequence of save times (s)."""
    entries = st.one_of(NON_FINITE, NEGATIVE, st.sampled_from(["1.0", None, True, 1j]))
    return st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, one_bad_entry(entries))


# ----------------------------------------------------------------------------------------
# Constructors: (factory, valid arguments, {argument: bad values})
# ----------------------------------------------------------------------------------------

VISCOUS = js.ViscousFriction(1.0, 10.0)
GAIT = js.LateralUndulation(0.5, 3.0, 0.5)
NOT_A_MODEL = st.one_of(
    st.text(max_size=3), st.none(), st.floats(), st.lists(st.floats(0, 1), max_size=2)
)

CONSTRUCTORS = {
    "SnakeRobot": (
        js.SnakeRobot,
        dict(n_links=3, half_length=0.07, mass=1.0, friction=VISCOUS, inertia=2e-3),
        dict(
            n_links=bad_count(2),
            half_length=bad_value("positive"),
            mass=bad_value("positive"),
            inertia=bad_value("positive", optional=True),
            friction=st.one_of(NOT_A_MODEL, st.just(GAIT)),
        ),
    ),
    "Environment": (
        js.Environment,
        dict(
            slope=0.1,
            downhill=0.5,
            pegs=[[0.0, 0.3, 0.05]],
            walls=[[0.0, -0.5, 1.5]],
            link_half_width=0.03,
            contact_stiffness=1e5,
            contact_damping_ratio=1.0,
            contact_friction=0.2,
            g=9.81,
        ),
        dict(
            slope=st.one_of(bad_value("nonnegative"), st.sampled_from([1.5708, 2.0, 1e3])),
            downhill=bad_value("finite"),
            pegs=st.one_of(
                NOT_A_NUMBER.filter(lambda v: v is not None),
                NON_FINITE,
                st.sampled_from(
                    [
                        [0.0, 1.0, 0.1],
                        [[0.0, 0.0]],
                        [[0.0, 0.0, -0.1]],
                        [[0.0, 0.0, 0.0]],
                        [[math.nan, 0.0, 0.1]],
                        [[0.0, math.inf, 0.1]],
                    ]
                ),
            ),
            walls=st.one_of(
                NOT_A_NUMBER.filter(lambda v: v is not None),
                NON_FINITE,
                st.sampled_from([[0.0, 1.0, 0.1], [[0.0, 0.0]], [[0.0, 0.0, math.nan]]]),
            ),
            link_half_width=bad_value("positive"),
            contact_stiffness=bad_value("positive"),
            contact_damping_ratio=bad_value("nonnegative"),
            contact_friction=bad_value("nonnegative"),
            g=bad_value("positive"),
        ),
    ),
    "ViscousFriction": (
        js.ViscousFriction,
        dict(ct=1.0, cn=10.0),
        dict(ct=bad_value("nonnegative"), cn=bad_value("nonnegative")),
    ),
    "CoulombFriction": (
        js.CoulombFriction,
        dict(mu_t=0.1, mu_n=0.5, g=9.81, smoothing=0.01),
        dict(
            mu_t=bad_value("nonnegative"),
            mu_n=bad_value("nonnegative"),
            g=bad_value("positive"),
            smoothing=bad_value("positive", optional=True),
        ),
    ),
    "DirectionalCoulombFriction": (
        js.DirectionalCoulombFriction,
        dict(mu_forward=0.1, mu_backward=0.2, mu_normal=0.5, g=9.81, smoothing=0.01),
        dict(
            mu_forward=bad_value("nonnegative"),
            mu_backward=bad_value("nonnegative"),
            mu_normal=bad_value("nonnegative"),
            g=bad_value("positive"),
            smoothing=bad_value("positive", optional=True),
        ),
    ),
    **{
        name: (
            cls,
            dict(amplitude=0.5, angular_frequency=3.0, phase_shift=0.5, offset=0.1),
            dict(
                amplitude=bad_value("nonnegative"),
                angular_frequency=bad_value("positive"),
                phase_shift=bad_value("finite"),
                offset=bad_value("finite"),
            ),
        )
        for name, cls in [("LateralUndulation", js.LateralUndulation), ("EelLike", js.EelLike)]
    },
    "JointGait": (
        js.JointGait,
        dict(amplitudes=[0.5, 0.4], phases=[0.0, 1.0], angular_frequency=3.0, offsets=[0.0, 0.1]),
        dict(
            amplitudes=bad_value("nonnegative"),
            phases=bad_value("finite"),
            angular_frequency=bad_value("positive"),
            offsets=bad_value("finite", optional=True),
        ),
    ),
    "HeadingControl": (
        js.HeadingControl,
        dict(gait=GAIT, gain=1.0, heading=0.2, max_offset=0.5),
        dict(
            gait=NOT_A_MODEL,
            gain=bad_value("nonnegative"),
            heading=bad_value("finite"),
            max_offset=bad_value("positive", optional=True),
        ),
    ),
    "PathFollowing": (
        js.PathFollowing,
        dict(
            gait=GAIT, waypoints=[[0.0, 0.0], [1.0, 0.0]], look_ahead=1.0, gain=0.2, max_offset=0.3
        ),
        dict(
            gait=NOT_A_MODEL,
            waypoints=st.one_of(
                NOT_A_NUMBER,
                NON_FINITE,
                st.sampled_from(
                    [
                        [0.0, 1.0],
                        [[0.0, 0.0]],
                        np.zeros((0, 2)),
                        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
                        [[0.0, 0.0], [math.nan, 1.0]],
                        [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]],
                        [[-1e308, 0.0], [1e308, 0.0]],
                    ]
                ),
            ),
            look_ahead=bad_value("positive"),
            gain=bad_value("nonnegative"),
            max_offset=bad_value("positive", optional=True),
        ),
    ),
    "LinearisingPD": (
        js.LinearisingPD,
        dict(kp=20.0, kd=5.0),
        dict(kp=bad_value("positive"), kd=bad_value("nonnegative")),
    ),
    "TorquePD": (
        js.TorquePD,
        dict(kp=2.0, kd=0.2, max_torque=1.0),
        dict(
            kp=bad_value("positive"),
            kd=bad_value("nonnegative"),
            max_torque=bad_value("positive", optional=True),
        ),
    ),
    **{
        name: (cls, dict(t_start=1.0, t_end=2.0), dict(t_start=bad_time(), t_end=bad_time()))
        for name, cls in [
            ("AverageSpeed", js.AverageSpeed),
            ("AverageForwardVelocity", js.AverageForwardVelocity),
            ("DistancePerEnergy", js.DistancePerEnergy),
        ]
    },
    "Objective": (
        js.Objective,
        dict(fn=lambda trajectory: 0.0, times=[1.0, 2.0]),
        dict(fn=NOT_A_MODEL, times=st.one_of(bad_times(), st.just([]), st.just([[1.0], [2.0]]))),
    ),
    "Constraint": (
        js.Constraint,
        dict(fn=lambda trajectory: 0.0, times=[1.0, 2.0], limit=1.0),
        dict(
            fn=NOT_A_MODEL,
            times=st.one_of(bad_times(), st.just([]), st.just([[1.0], [2.0]])),
            limit=st.one_of(bad_value("finite"), st.just([1.0, 2.0])),
        ),
    ),
    "MeanPowerLimit": (
        js.MeanPowerLimit,
        dict(max_power=1.0, t_start=1.0, t_end=2.0),
        dict(
            max_power=st.one_of(bad_value("positive"), st.just([1.0, 2.0])),
            t_start=bad_time(),
            t_end=bad_time(),
        ),
    ),
    **{
        name: (
            cls,
            {limit: 1.0, "t_start": 1.0, "t_end": 2.0, "num": 5},
            {
                limit: st.one_of(bad_value("positive"), st.just([1.0, 2.0])),
                "t_start": bad_time().filter(lambda v: v is not None),
                "t_end": bad_time().filter(lambda v: v is not None),
                "num": bad_count(2, optional=True),
            },
        )
        for name, cls, limit in [
            ("TorqueLimit", js.TorqueLimit, "max_torque"),
            ("JointAngleLimit", js.JointAngleLimit, "max_angle"),
        ]
    },
    "SteadyCostOfTransport": (
        js.SteadyCostOfTransport,
        dict(absolute=True, gravity=9.81),
        dict(absolute=NOT_A_MODEL, gravity=bad_value("positive")),
    ),
    "SteadyPowerLimit": (
        js.SteadyPowerLimit,
        dict(max_power=1.0, absolute=False),
        dict(max_power=st.one_of(bad_value("positive"), st.just([1.0, 2.0])), absolute=NOT_A_MODEL),
    ),
    "AugmentedLagrangian": (
        js.AugmentedLagrangian,
        dict(weight=10.0, growth=2.0, max_weight=1e3, update_every=10, margin=1e-3, width=0.1),
        dict(
            weight=st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, ZERO, st.just(np.ones(2))),
            growth=st.one_of(NOT_A_NUMBER, NON_FINITE, st.floats(-10, 0.999)),
            max_weight=st.one_of(NOT_A_NUMBER, NON_FINITE, st.floats(-10, 9.99)),
            update_every=bad_count(1),
            margin=st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, st.floats(1.0, 10.0)),
            width=st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, ZERO),
        ),
    ),
}


def test_every_public_model_is_in_the_corpus():
    """A new public model with constructor arguments must join the corpus."""
    models = (js.AbstractFriction, js.AbstractGait, js.AbstractController)
    # CallableGait wraps any function, SteadyVelocity takes no argument: nothing to check
    skipped = {"CallableGait", "SteadyVelocity"}
    public = {
        name
        for name, value in vars(js).items()
        if isinstance(value, type)
        and issubclass(value, (*models, js.AbstractObjective, js.AbstractConstraint))
        and not name.startswith("Abstract")
    }
    assert public - skipped <= set(CONSTRUCTORS), public - skipped - set(CONSTRUCTORS)


@pytest.mark.parametrize("name", list(CONSTRUCTORS))
@pytest.mark.filterwarnings("ignore:A JAX array is being set as static")  # a model as a number
@CHEAP
@given(data=st.data())
def test_constructors_refuse_bad_arguments(name, data):
    factory, valid, bad = CONSTRUCTORS[name]
    argument = data.draw(st.sampled_from(sorted(bad)), label="argument")
    value = data.draw(bad[argument], label="value")
    TRIED["constructors"] += 1
    refused(lambda: factory(**{**valid, argument: value}), argument)


# Non-numeric values tried on every numeric parameter, whatever Hypothesis draws: the
# generated corpus changes between Hypothesis versions, and these cases must stay in it.
# A string such as "," reaches NumPy's dtype parser if it is not refused first.
EXPLICIT_NON_NUMERIC = [
    "",
    ",",
    "1.5",
    "(",
    "[1.0]",
    b"1",
    b"\x00",
    None,
    [","],
    ["1.0"],
    [None],
    [1.0, None],
    [1.0, "x"],
    (0.5, ","),
    [[1.0], [","]],
    [b"1"],
    {},
    {"a": 1.0},
    {1.0},
    frozenset({1.0}),
    object(),
    print,
    int,
    Ellipsis,
    np.array([","]),
    np.array(["1.0", "2.0"]),
    np.array([1.0, None], dtype=object),
    np.array(","),
]


def _is_numeric(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    return isinstance(value, list) and all(isinstance(v, (int, float, list)) for v in value)


def refused_as_not_a_number(build, name: str, value) -> None:
    """`build()` raises a `TypeError` that names `name` and shows what was given."""
    with pytest.raises(TypeError) as info:
        build()
    message = str(info.value)
    assert name in message, f"TypeError does not name {name!r}: {message}"
    # It shows the value given, or the entry of it that is not a number.
    entries = value if isinstance(value, (list, tuple)) else []
    shown = [repr(v) for v in (value, *entries) if len(repr(v)) <= 60]
    assert not shown or any(s in message for s in shown), f"shows none of {shown}: {message}"


EXPLICIT_ARGUMENTS = [
    (name, argument)
    for name, (_, valid, _) in CONSTRUCTORS.items()
    for argument, default in valid.items()
    if _is_numeric(default)
]


@pytest.mark.parametrize("name, argument", EXPLICIT_ARGUMENTS)
@pytest.mark.filterwarnings("ignore:A JAX array is being set as static")
def test_constructors_refuse_explicit_non_numeric_values(name, argument):
    factory, valid, _ = CONSTRUCTORS[name]
    default = inspect.signature(factory).parameters[argument].default
    for value in EXPLICIT_NON_NUMERIC:
        if value is None and default is None:
            continue  # None is this argument's default: "not set"
        TRIED["explicit"] += 1
        build = lambda value=value: factory(**{**valid, argument: value})
        refused_as_not_a_number(build, argument, value)


NUMBER_ARGUMENTS = [
    (name, argument)
    for name, (_, valid, _) in CONSTRUCTORS.items()
    for argument, default in valid.items()
    if isinstance(default, (int, float)) and not isinstance(default, bool)
]


@pytest.mark.parametrize("name, argument", NUMBER_ARGUMENTS)
@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(value=HUGE)
def test_constructors_refuse_huge_values_or_stay_finite(name, argument, value):
    factory, valid, _ = CONSTRUCTORS[name]
    TRIED["huge values"] += 1
    refused_or_finite(lambda: factory(**{**valid, argument: value}), argument)


def test_huge_robot_whose_default_inertia_overflows_is_refused():
    TRIED["huge values"] += 1
    refused(lambda: js.SnakeRobot(3, 1e300, 1.0, VISCOUS), "half_length", "mass")


@CHEAP
@given(
    sizes=st.lists(st.integers(2, 5), min_size=2, max_size=3, unique=True),  # 1 broadcasts
    inertia=st.booleans(),
)
def test_robot_refuses_batch_shapes_that_do_not_broadcast(sizes, inertia):
    TRIED["shapes"] += 1
    half_length, mass = jnp.full(sizes[0], 0.07), jnp.ones(sizes[1])
    extra = dict(inertia=jnp.full(sizes[-1], 1e-3)) if inertia and len(sizes) == 3 else {}
    refused(lambda: js.SnakeRobot(3, half_length, mass, VISCOUS, **extra), "half_length", "mass")


@CHEAP
@given(
    lengths=st.tuples(st.integers(0, 4), st.integers(0, 4), st.integers(0, 4)),
    scalar=st.booleans(),
)
def test_joint_gait_refuses_mismatched_shapes(lengths, scalar):
    n_amplitudes, n_phases, n_offsets = lengths
    if not scalar and n_amplitudes == n_phases == n_offsets and n_amplitudes > 0:
        n_offsets += 1  # every case here has a wrong shape
    TRIED["shapes"] += 1
    amplitudes = 0.5 if scalar else np.full(n_amplitudes, 0.5)
    phases, offsets = np.zeros(n_phases), np.zeros(n_offsets)
    build = lambda: js.JointGait(amplitudes, phases, 3.0, offsets)
    if scalar or n_amplitudes != n_phases:
        refused(build, "amplitudes", "phases")
    elif n_amplitudes == 0:
        refused(build, "amplitudes")
    else:
        refused(build, "offsets")


# ----------------------------------------------------------------------------------------
# simulate and sweep: refused before any solve
# ----------------------------------------------------------------------------------------

N = 3
ROBOT = js.SnakeRobot(N, 0.07, 1.0, VISCOUS)
CONTROLLER = js.LinearisingPD(20.0, 5.0)
T1 = 0.1
STATE = 2 * N + 4


class SolveStarted(AssertionError):
    """A rollout began: its arguments were not refused up front."""


def _solve_started(*args, **kwargs):
    raise SolveStarted("a solve started: the bad argument was not refused before it")


@contextlib.contextmanager
def no_solve():
    """Replace the solves of `simulate` and `sweep` by a failure of the test."""
    with pytest.MonkeyPatch.context() as patch:
        simulate_module = importlib.import_module("jaxsnake._simulate")
        patch.setattr(simulate_module, "_simulate_one", _solve_started)
        patch.setattr(simulate_module, "_simulate_batch", _solve_started)
        sweep_module = importlib.import_module("jaxsnake._sweep")
        patch.setattr(sweep_module, "_compute_chunk", _solve_started)
        patch.setattr(sweep_module, "_timescale_order", _solve_started)
        yield


def _not(*valid):
    return lambda value: not any(value is v for v in valid)


_SCALAR_SHAPES = st.sampled_from([[0.05, 0.1], np.ones((2, 2)), np.zeros((0,))])
# Valid but huge values are left out (a horizon or tolerance of 1e300 is a valid number
# that would start a solve); huge values that are out of range are kept.
ROLLOUT_ARGUMENTS = {
    "robot": st.one_of(NOT_A_MODEL, st.just(GAIT), st.just(VISCOUS), _OBJECTS),
    # Any callable is a gait (`CallableGait`), so the bad values here are not callable.
    "gait": st.one_of(NOT_A_MODEL, st.just(CONTROLLER), st.sampled_from([object(), 3, "gait"])),
    "controller": st.one_of(NOT_A_MODEL, st.just(GAIT), _OBJECTS),
    "t1": st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, ZERO, _SCALAR_SHAPES, st.just(10**400)),
    "t0": st.one_of(
        NOT_A_NUMBER,
        NON_FINITE,
        st.floats(T1, 1e300),
        st.sampled_from([10**30, 10**400]),
        _SCALAR_SHAPES,
    ),
    "ts": st.one_of(
        NOT_A_NUMBER.filter(lambda v: v is not None),
        one_bad_entry(st.one_of(NON_FINITE, NEGATIVE, st.floats(T1 * 1.01, 1e300), HUGE)),
        st.sampled_from([[0.08, 0.02], np.zeros((0,)), np.zeros((2, 2)), 0.05]),
    ),
    "x0": st.one_of(
        NOT_A_NUMBER.filter(lambda v: v is not None),
        st.integers(0, STATE - 1).flatmap(
            lambda k: NON_FINITE.map(lambda v, k=k: np.insert(np.zeros(STATE - 1), k, v))
        ),
        st.integers(0, 2 * STATE).filter(lambda n: n != STATE).map(np.zeros),
        st.just(np.zeros((2, 2, STATE))),
        st.just([10**400] * STATE),
    ),
    "rtol": st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, ZERO, _SCALAR_SHAPES),
    "atol": st.one_of(NOT_A_NUMBER, NON_FINITE, NEGATIVE, ZERO, _SCALAR_SHAPES),
    "max_steps": bad_count(1, optional=True),
    "dt0": st.one_of(
        NOT_A_NUMBER.filter(lambda v: v is not None), NON_FINITE, NEGATIVE, ZERO, _SCALAR_SHAPES
    ),
    "solver": st.one_of(
        NOT_A_MODEL.filter(lambda v: v is not None), st.just("Tsit5"), st.just(diffrax.Tsit5)
    ),
    "adjoint": st.one_of(
        NOT_A_MODEL.filter(lambda v: v is not None), st.just(diffrax.RecursiveCheckpointAdjoint)
    ),
}
SWEEP_ARGUMENTS = {
    "x0": st.one_of(
        ROLLOUT_ARGUMENTS["x0"],
        st.integers(0, STATE - 1).flatmap(
            lambda k: NON_FINITE.map(lambda v, k=k: np.insert(np.zeros((2, STATE - 1)), k, v, 1))
        ),
        st.just(np.zeros((0, STATE))),  # a batch of no rollouts
    ),
    "chunk_size": bad_count(1, optional=True),
    "progress": st.one_of(
        st.integers(), st.floats(), st.text(max_size=3), st.none(), st.just([True])
    ),
    "checkpoint_dir": st.one_of(
        st.integers(),
        st.floats(),
        st.booleans(),
        st.just(""),
        st.binary(min_size=1, max_size=3),
        st.lists(st.text(min_size=1, max_size=2), min_size=1, max_size=2),
        st.dictionaries(st.text(max_size=2), st.text(max_size=2), max_size=1),
        _OBJECTS,
    ),
    "devices": st.one_of(
        st.integers(),
        st.floats(),
        st.just([]),
        st.just("cpu"),
        st.lists(st.one_of(st.text(max_size=3), st.integers()), min_size=1, max_size=2),
        st.dictionaries(st.text(max_size=2), st.integers(), min_size=1, max_size=1),
        _OBJECTS,
    ),
    "engine": st.one_of(
        st.text(max_size=12).filter(lambda v: v not in ("shared", "per_rollout")),
        NOT_A_NUMBER.filter(lambda v: not isinstance(v, str)),
        st.just(np.ones((2, 2))),
    ),
    "group_by_timescale": st.one_of(
        st.integers(), st.floats(), st.text(max_size=3), st.none(), st.just([True])
    ),
}


@CHEAP
@given(data=st.data())
def test_simulate_refuses_bad_arguments_before_solving(data):
    argument = data.draw(st.sampled_from(sorted(ROLLOUT_ARGUMENTS)), label="argument")
    value = data.draw(ROLLOUT_ARGUMENTS[argument], label="value")
    arguments = {**dict(robot=ROBOT, gait=GAIT, controller=CONTROLLER, t1=T1), argument: value}
    TRIED["simulate"] += 1
    with no_solve():
        refused(lambda: js.simulate(**arguments), argument)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(data=st.data())
def test_sweep_refuses_bad_arguments_before_solving(data):
    table = {**ROLLOUT_ARGUMENTS, **SWEEP_ARGUMENTS}
    argument = data.draw(st.sampled_from(sorted(table)), label="argument")
    value = data.draw(table[argument], label="value")
    arguments = {**dict(robot=ROBOT, gait=GAIT, controller=CONTROLLER, t1=T1), argument: value}
    TRIED["sweep"] += 1
    with no_solve():
        refused(lambda: js.sweep(**arguments), argument)


_EXPLICIT_ROLLOUT_ARGUMENTS = ["t1", "t0", "ts", "x0", "rtol", "atol", "max_steps", "dt0"]


@pytest.mark.parametrize(
    "run, argument",
    [
        *[("simulate", a) for a in _EXPLICIT_ROLLOUT_ARGUMENTS],
        *[("sweep", a) for a in [*_EXPLICIT_ROLLOUT_ARGUMENTS, "chunk_size"]],
    ],
)
def test_rollouts_refuse_explicit_non_numeric_values_before_solving(run, argument):
    parameters = inspect.signature(getattr(js, run)).parameters
    if argument in parameters:
        default = parameters[argument].default
    else:  # a keyword shortcut of `SolveOptions` (`**shortcuts`), None when not given
        assert argument in js.SolveShortcuts.__annotations__, argument
        default = None
    for value in EXPLICIT_NON_NUMERIC:
        if value is None and default is None:
            continue  # None is this argument's default
        arguments = {**dict(robot=ROBOT, gait=GAIT, controller=CONTROLLER, t1=T1), argument: value}
        TRIED["explicit"] += 1
        with no_solve():
            refused_as_not_a_number(lambda a=arguments: getattr(js, run)(**a), argument, value)


def _problem(batched: dict):
    """The robot, gait and controller with the parameters `batched` ({path: value}) set."""
    tables = dict(
        robot=dict(half_length=0.07, mass=1.0, ct=1.0, cn=10.0),
        gait=dict(amplitude=0.5, angular_frequency=3.0, phase_shift=0.5),
        controller=dict(kp=20.0, kd=5.0),
    )
    for path, value in batched.items():
        tables[path.split(".")[0]][path.split(".")[-1]] = value
    robot = tables["robot"]
    friction = js.ViscousFriction(robot.pop("ct"), robot.pop("cn"))
    return (
        js.SnakeRobot(N, friction=friction, **robot),
        js.LateralUndulation(**tables["gait"]),
        js.LinearisingPD(**tables["controller"]),
    )


# The scalar parameters a sweep may batch, by path.
BATCHABLE = [
    "robot.half_length",
    "robot.mass",
    "robot.friction.ct",
    "robot.friction.cn",
    "gait.amplitude",
    "gait.angular_frequency",
    "gait.phase_shift",
    "controller.kp",
    "controller.kd",
]


@CHEAP
@given(
    paths=st.lists(st.sampled_from([*BATCHABLE, "x0"]), min_size=2, max_size=2, unique=True),
    sizes=st.lists(st.integers(1, 5), min_size=2, max_size=2, unique=True),
)
def test_sweep_refuses_mismatched_batch_sizes(paths, sizes):
    """Two batched parameters of different batch sizes: the error names both."""
    TRIED["batch sizes"] += 1
    batched = {p: np.full(n, 0.5) for p, n in zip(paths, sizes, strict=True) if p != "x0"}
    x0 = {p: np.zeros((n, STATE)) for p, n in zip(paths, sizes, strict=True)}.get("x0")
    with no_solve():
        refused(lambda: js.sweep(*_problem(batched), T1, x0=x0), *[p.split(".")[-1] for p in paths])


@FEW
@given(path=st.sampled_from(BATCHABLE), shape=st.sampled_from([(2, 2), (1, 3), (2, 1, 1)]))
def test_sweep_refuses_more_than_one_batch_axis(path, shape):
    TRIED["batch sizes"] += 1
    with no_solve():
        refused(lambda: js.sweep(*_problem({path: np.full(shape, 0.5)}), T1), path)


@CHEAP
@given(
    paths=st.lists(st.sampled_from([*BATCHABLE, "x0"]), min_size=2, max_size=2, unique=True),
    sizes=st.lists(st.integers(1, 5), min_size=2, max_size=2, unique=True),
)
def test_simulate_refuses_mismatched_batch_sizes(paths, sizes):
    """A batch given to `simulate` is checked as `sweep` checks it: the error names both."""
    TRIED["simulate"] += 1
    batched = {p: np.full(n, 0.5) for p, n in zip(paths, sizes, strict=True) if p != "x0"}
    x0 = {p: np.zeros((n, STATE)) for p, n in zip(paths, sizes, strict=True)}.get("x0")
    with no_solve():
        refused(
            lambda: js.simulate(*_problem(batched), T1, x0=x0), *[p.split(".")[-1] for p in paths]
        )


@FEW
@given(path=st.sampled_from(BATCHABLE), shape=st.sampled_from([(2, 2), (1, 3), (2, 1, 1)]))
def test_simulate_refuses_more_than_one_batch_axis(path, shape):
    TRIED["simulate"] += 1
    with no_solve():
        refused(lambda: js.simulate(*_problem({path: np.full(shape, 0.5)}), T1), path)


@pytest.mark.parametrize("n_entries", [1, 4])
def test_simulate_refuses_a_joint_gait_for_another_robot(n_entries):
    # Found while the rollout is traced, before any step: run without `no_solve`.
    TRIED["simulate"] += 1
    gait = js.JointGait(np.full(n_entries, 0.3), np.zeros(n_entries), 3.0)
    refused(lambda: js.simulate(ROBOT, gait, CONTROLLER, T1), "amplitudes")


def _zero_gait(t):
    return 0.0, 0.0, 0.0


@pytest.mark.parametrize(
    "gait, phrase",
    [
        (lambda t, n: _zero_gait(t), "signature"),  # fn(t, n): the time alone is passed
        (lambda: _zero_gait(0.0), "signature"),
        (lambda t: (0.0, 0.0), "must return"),
        (lambda t: jnp.zeros(3), "must return"),
        (lambda t: (jnp.zeros(5), 0.0, 0.0), "shape (5,)"),  # the robot has 2 joints
    ],
    ids=["two-arguments", "no-argument", "two-outputs", "an-array", "wrong-length"],
)
def test_simulate_refuses_a_callable_gait_of_the_wrong_form_naming_gait(gait, phrase):
    # A wrong signature is refused up front; a wrong output while the rollout is traced.
    TRIED["simulate"] += 1
    refused(lambda: js.simulate(ROBOT, gait, CONTROLLER, T1), "gait", phrase)


@pytest.mark.parametrize("times", [[], (), np.zeros(0)])
@pytest.mark.parametrize("factory", [js.Objective, js.Constraint])
def test_objectives_and_constraints_refuse_empty_save_times(factory, times):
    TRIED["constructors"] += 1
    refused(lambda: factory(lambda trajectory: 0.0, times), "times", "at least one")


# ----------------------------------------------------------------------------------------
# Configurations
# ----------------------------------------------------------------------------------------

TOML_NOT_A_NUMBER = st.one_of(
    st.text(max_size=4),
    st.booleans(),
    st.lists(st.floats(0, 1), min_size=1, max_size=2),
    st.lists(st.text(max_size=2), max_size=2),
    st.dictionaries(st.text(min_size=1, max_size=2), st.integers(0, 3), max_size=2),
)
TOML_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
_NAMES = {
    "auto",
    *C.SOLVERS,
    *(
        name
        for family in (js.AbstractFriction, js.AbstractGait, js.AbstractController)
        for name in config_models(family)
    ),
}


def toml_bad(domain: str):
    """TOML values that are not numbers of `domain` ("positive", "nonnegative", "finite")."""
    bad = [TOML_NOT_A_NUMBER, TOML_NON_FINITE]
    if domain in ("positive", "nonnegative"):
        bad.append(st.floats(max_value=-1e-12, allow_infinity=False, allow_nan=False))
        bad.append(st.integers(-(2**63), -1))
    if domain == "positive":
        bad.append(st.sampled_from([0, 0.0]))
    return st.one_of(*bad)


def toml_bad_count(minimum: int):
    return st.one_of(
        st.text(max_size=3),
        st.booleans(),
        st.floats(),
        st.lists(st.integers(0, 3), max_size=2),
        st.integers(-(2**63), minimum - 1),
    )


def toml_bad_entries(domain: str, length: int | None):
    """Lists of numbers with one bad entry; for a joint gait (`length`), also wrong lengths."""
    entry = toml_bad(domain).filter(lambda v: not isinstance(v, (list, dict)))
    lists = st.tuples(st.lists(st.just(0.1), max_size=4), entry).map(lambda t: [*t[0], t[1]])
    if length is not None:
        lists = lists.map(lambda v: (v + [0.1] * length)[: max(length, len(v))])
        lists = st.one_of(
            lists, st.integers(0, 12).filter(lambda n: n != length).map(lambda n: [0.1] * n)
        )
    else:
        lists = st.one_of(lists, st.just([]))
    return st.one_of(lists, st.text(max_size=3), st.booleans(), st.floats(0, 1))


def toml_bad_name():
    return st.one_of(
        st.text(max_size=8).filter(lambda v: v not in _NAMES),
        TOML_NOT_A_NUMBER.filter(lambda v: not isinstance(v, str)),
        st.floats(),
    )


_JOINT_GAIT = {"gait": {"type": "joint_gait", "amplitudes": [0.1] * 9, "phases": [0.0] * 9}}
_COULOMB = {"friction": {"model": "coulomb", "smoothing": 0.01}}
_DIRECTIONAL = {"friction": {"model": "directional_coulomb", "smoothing": 0.01}}
_TORQUE_PD = {"controller": {"type": "torque_pd", "max_torque": 1.0}}
_SWEEP = {"sweep": {"amplitude": [0.3, 0.5], "window": 4.0, "chunk_size": 2}}
_WINDOW_TOO_LONG = st.floats(20.01, 1e300)  # longer than simulation.t1 - t0 = 20 s
# (the tables the key needs, section, key, kind of value, bad values)
CONFIG_KEYS = [
    ({}, "robot", "n_links", "count", toml_bad_count(2)),
    ({}, "robot", "half_length", "number", toml_bad("positive")),
    ({}, "robot", "mass", "number", toml_bad("positive")),
    ({}, "robot", "inertia", "number", toml_bad("positive")),
    ({}, "friction", "model", "name", toml_bad_name()),
    ({}, "friction", "ct", "number", toml_bad("nonnegative")),
    ({}, "friction", "cn", "number", toml_bad("nonnegative")),
    (_COULOMB, "friction", "mu_t", "number", toml_bad("nonnegative")),
    (_COULOMB, "friction", "mu_n", "number", toml_bad("nonnegative")),
    (_COULOMB, "friction", "g", "number", toml_bad("positive")),
    (_COULOMB, "friction", "smoothing", "number", toml_bad("positive")),
    (_DIRECTIONAL, "friction", "mu_forward", "number", toml_bad("nonnegative")),
    (_DIRECTIONAL, "friction", "mu_backward", "number", toml_bad("nonnegative")),
    (_DIRECTIONAL, "friction", "mu_normal", "number", toml_bad("nonnegative")),
    ({}, "gait", "type", "name", toml_bad_name()),
    ({}, "gait", "amplitude", "number", toml_bad("nonnegative")),
    ({}, "gait", "angular_frequency", "number", toml_bad("positive")),
    ({}, "gait", "phase_shift", "number", toml_bad("finite")),
    ({}, "gait", "offset", "number", toml_bad("finite")),
    ({}, "gait", "heading_gain", "number", toml_bad("nonnegative")),
    ({"gait": {"heading_gain": 1.0}}, "gait", "heading", "number", toml_bad("finite")),
    (_JOINT_GAIT, "gait", "amplitudes", "list", toml_bad_entries("nonnegative", 9)),
    (_JOINT_GAIT, "gait", "phases", "list", toml_bad_entries("finite", 9)),
    (_JOINT_GAIT, "gait", "offsets", "list", toml_bad_entries("finite", 9)),
    ({}, "controller", "type", "name", toml_bad_name()),
    ({}, "controller", "kp", "number", toml_bad("positive")),
    ({}, "controller", "kd", "number", toml_bad("nonnegative")),
    (_TORQUE_PD, "controller", "max_torque", "number", toml_bad("positive")),
    ({}, "simulation", "t1", "number", st.one_of(toml_bad("finite"), st.floats(-1e300, 0.0))),
    ({}, "simulation", "t0", "number", st.one_of(toml_bad("finite"), st.floats(20.0, 1e300))),
    ({}, "simulation", "n_save", "count", toml_bad_count(2)),
    ({}, "simulation", "rtol", "number", toml_bad("positive")),
    ({}, "simulation", "atol", "number", toml_bad("positive")),
    ({}, "simulation", "max_steps", "count", toml_bad_count(1)),
    ({}, "simulation", "solver", "name", toml_bad_name()),
    (_SWEEP, "sweep", "window", "number", st.one_of(toml_bad("positive"), _WINDOW_TOO_LONG)),
    (_SWEEP, "sweep", "chunk_size", "count", toml_bad_count(1)),
    (_SWEEP, "sweep", "amplitude", "values", toml_bad_entries("nonnegative", None)),
]
CONFIG_KEY_IDS = [f"{section}.{key}" for _, section, key, _, _ in CONFIG_KEYS]


def _config(needs: dict, section: str, key: str, value) -> dict:
    """The default configuration with the tables `needs` and `section.key = value`."""
    config = C.merge(C.default_config(), needs)
    config[section] = {**config[section], key: value}
    return config


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(data=st.data())
def test_validate_refuses_bad_values_naming_the_key(data):
    needs, section, key, _, bad = data.draw(st.sampled_from(CONFIG_KEYS), label="key")
    value = data.draw(bad, label="value")
    TRIED["configurations"] += 1
    refused(
        lambda: C.validate(_config(needs, section, key, value)),
        f"{section}.{key}",
        error=C.ConfigError,
    )


# TOML holds no None or objects, but strings, lists of strings, tables and booleans, in
# every number's place, whatever Hypothesis draws.
EXPLICIT_TOML_NON_NUMERIC = [
    "",
    ",",
    "1.5",
    "[1.0]",
    [","],
    ["a", 1.0],
    [[","]],
    {},
    {"a": 1},
    True,
]


@pytest.mark.parametrize("spec", [s for s in CONFIG_KEYS if s[3] != "name"], ids=lambda s: s[2])
def test_validate_refuses_explicit_non_numeric_values_naming_the_key(spec, tmp_path):
    needs, section, key, _, _ = spec
    for value in EXPLICIT_TOML_NON_NUMERIC:
        TRIED["explicit"] += 1
        config = _config(needs, section, key, value)
        refused(lambda config=config: C.validate(config), f"{section}.{key}", error=C.ConfigError)
    path = tmp_path / "bad.toml"  # and once through a file, for the loader's own path
    C.save_config(_config(needs, section, key, [","]), path)
    refused(lambda: C.load_config(path), f"{section}.{key}", str(path), error=C.ConfigError)


@FEW
@given(data=st.data())
def test_load_config_refuses_bad_values_naming_the_key(data, tmp_path_factory):
    needs, section, key, _, bad = data.draw(st.sampled_from(CONFIG_KEYS), label="key")
    value = data.draw(bad, label="value")
    path = tmp_path_factory.mktemp("config") / "bad.toml"
    C.save_config(_config(needs, section, key, value), path)
    TRIED["configurations"] += 1
    refused(lambda: C.load_config(path), f"{section}.{key}", str(path), error=C.ConfigError)


_TOML_HUGE = st.one_of(
    st.floats(min_value=1e250, max_value=1.7e308),
    st.floats(min_value=-1.7e308, max_value=-1e250),
    st.integers(2**53, 2**63 - 1),
)


@FEW
@given(data=st.data())
def test_validate_refuses_huge_values_or_builds_finite_models(data):
    numbers = [spec for spec in CONFIG_KEYS if spec[3] != "name"]
    needs, section, key, kind, _ = data.draw(st.sampled_from(numbers), label="key")
    value = data.draw(st.integers(2**53, 2**63 - 1) if kind == "count" else _TOML_HUGE)
    value = {"list": [value] * 9, "values": [value]}.get(kind, value)
    TRIED["configurations"] += 1

    def build():
        checked = C.validate(_config(needs, section, key, value))
        # A huge count is a valid count whose arrays (n_save save times) are not built here.
        return () if kind == "count" else C.build(checked)[:3]

    refused_or_finite(build, f"{section}.{key}")


@FEW
@given(
    section=st.sampled_from(C.SECTIONS),
    value=st.one_of(st.text(max_size=3), st.floats(), st.lists(st.integers(), max_size=2)),
)
def test_validate_refuses_a_table_that_is_not_a_table(section, value):
    config = C.merge(C.default_config(), _SWEEP)
    config[section] = value
    TRIED["configurations"] += 1
    refused(lambda: C.validate(config), section, error=C.ConfigError)


# ----------------------------------------------------------------------------------------
# Runs too large to fit: refused before anything is allocated
# ----------------------------------------------------------------------------------------

_HUGE_ROBOT = js.SnakeRobot(10**8, 0.07, 1.0, VISCOUS)


def _refused_for_memory(build, *names: str) -> None:
    with pytest.raises(ValueError) as info:
        build()
    message = str(info.value)
    for name in (*names, "need at least", "is available"):
        assert name in message, message


def test_simulate_refuses_a_robot_too_large_for_memory():
    ts = np.linspace(0.0, T1, 401)
    with no_solve():
        _refused_for_memory(
            lambda: js.simulate(_HUGE_ROBOT, GAIT, CONTROLLER, T1, ts=ts), "n_links", "ts"
        )


def test_sweep_refuses_a_batch_too_large_for_memory():
    # 10^8 rollouts of the 3-link robot at 401 save times: saved outputs of about 5 TB.
    robot = js.SnakeRobot(N, 0.07, jnp.ones(10**8, jnp.float32), VISCOUS)
    with no_solve():
        _refused_for_memory(
            lambda: js.sweep(robot, GAIT, CONTROLLER, T1, ts=np.linspace(0.0, T1, 401)),
            "n_links",
            "batch of 100000000 rollouts",
        )


@pytest.mark.parametrize(
    "section, key, value",
    [("robot", "n_links", 10**8), ("simulation", "n_save", 2**60)],
)
def test_a_configuration_too_large_for_memory_is_refused_naming_the_key(
    section, key, value, tmp_path, capsys
):
    config = _config({}, section, key, value)
    with pytest.raises(C.ConfigError) as info:
        C.validate(config)
    assert info.value.key == f"{section}.{key}"
    for name in ("robot.n_links", "simulation.n_save", "need at least", "is available"):
        assert name in str(info.value)
    # The command line says so in one line, with exit code 2, and writes nothing.
    path = tmp_path / "big.toml"
    C.save_config(config, path)
    out = tmp_path / "out"
    assert cli.main(["simulate", "--config", str(path), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert "\n" not in error and f"{section}.{key}" in error and "need at least" in error
    assert not out.exists()
