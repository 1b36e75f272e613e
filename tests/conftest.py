"""pytest's set-up for the jaxsnake tests: float64 on, XLA's quick compilation, this
folder importable, the longest modules first, and the bad-input corpus's count.

float64 is switched on before any test module imports JAX, so that comparisons against
the NumPy reference can be made to ~1e-9 relative; float32 checks build their inputs
explicitly as float32. The shared helpers are in `helpers.py`. The suite runs under
pytest-xdist, a module to a worker (`addopts` in pyproject.toml).
"""

from __future__ import annotations

import collections
import os
import subprocess
import sys

# XLA compiles the suite's many small programs quickly: compiling, not running, is where
# the tests spend their time.
# - The lowest backend optimisation level changes how LLVM optimises the machine code.
# - Without the fusion emitters, XLA:CPU emits its fused loops with its older elemental
#   emitter, which compiles the suite's rollouts about a quarter faster (and runs them no
#   slower).
# - Without LLVM's expensive passes (loop and SLP vectorisation, among others), the
#   backend compilation of three of the heaviest modules took 9 % less time (38.5 s
#   against 42.5 s over 41 tests, side by side, one core each); viscous, exact-Coulomb
#   and torque-limited rollouts and a gradient came out bitwise the same as without it.
# None changes the floating-point semantics (no fast-math). Against XLA's defaults the
# results differ by rounding alone, which an adaptive step carries on: 2e-8 relative in a
# 5-s viscous rollout, 2e-13 on exact Coulomb ground, 6e-16 in a gradient. Set in the
# environment, before JAX is imported, so that the xdist workers and the subprocesses the
# tests start (the command line, the notebooks' kernels) inherit them. A run may set
# XLA_FLAGS itself.
QUICK_COMPILE_FLAGS = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_llvm_disable_expensive_passes=true",
)


def _xla_accepts(flags: str) -> bool:
    """Whether this jaxlib knows the flags: an unknown XLA flag aborts the process."""
    probe = [sys.executable, "-c", "import jax; jax.devices()"]
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    return subprocess.run(probe, env=env, capture_output=True, timeout=120).returncode == 0


if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    flags = os.environ.get("XLA_FLAGS", "")
    quick = f"{flags} {' '.join(QUICK_COMPILE_FLAGS)}".strip()
    fallback = f"{flags} {QUICK_COMPILE_FLAGS[0]}".strip()
    os.environ["XLA_FLAGS"] = quick if _xla_accepts(quick) else fallback

# The compiled programs' debug locations without the Python tracebacks of every operation:
# lowering writes less, and the tests' programs (and results) are otherwise the same. An
# error still names its cause; only the locations in XLA's dumps are shorter.
os.environ.setdefault("JAX_INCLUDE_FULL_TRACEBACKS_IN_LOCATIONS", "false")
os.environ.setdefault("JAX_TRACEBACK_IN_LOCATIONS_LIMIT", "0")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

# `helpers` and `reference` live beside this file; make them importable whatever
# pytest's import mode.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


# How many bad inputs tests/test_bad_input.py tried, printed at the end of the run.
BAD_INPUTS_TRIED = pytest.StashKey[collections.Counter]()


def pytest_configure(config):
    config.stash[BAD_INPUTS_TRIED] = collections.Counter()


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """An xdist worker finished: add the bad inputs it tried."""
    tried = getattr(node, "workeroutput", {}).get("bad_inputs_tried")
    if tried:
        node.config.stash[BAD_INPUTS_TRIED].update(tried)


def pytest_terminal_summary(terminalreporter, config):
    tried = config.stash.get(BAD_INPUTS_TRIED, None)
    if tried:
        terminalreporter.write_line(
            f"test_bad_input: {sum(tried.values())} bad inputs tried "
            f"({', '.join(f'{k}: {v}' for k, v in sorted(tried.items()))})"
        )


# The modules in the order the workers take them: the longest first, so that no worker is
# left with a long one at the end (longest-processing-time first; pyproject.toml's
# `--no-loadscope-reorder` keeps this order, which xdist would otherwise replace with one by
# the number of tests). The notebooks run one after another in a kernel of their own. The order
# is that of the modules' measured times on two cores; the shorter rest follow.
LONGEST_FIRST = (
    "test_notebooks.py",
    "test_simulate.py",
    "test_sweep.py",
    "test_periodic.py",
    "test_steady.py",
    "test_time_stepping.py",
    "test_batched_simulate.py",
    "test_environment.py",
    "test_torque_scheme.py",
    "test_torque_stepping.py",
    "test_large_robots.py",
    "test_cli_misuse.py",
    "test_optimise_gait.py",
    "test_extending.py",
    "test_dynamics.py",
    "test_gradients.py",
    "test_optimise_sqp.py",
    "test_problems.py",
    "test_cli.py",
    "test_fit.py",
    "test_joint_space.py",
    "test_plot.py",
    "test_faults.py",
    "test_path_following.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: modules stay whole
