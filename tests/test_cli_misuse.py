"""Every misuse of the command line, through a real process: a usage error (a missing or bad
option, an unknown option, a missing or malformed configuration, a bad key or value in it)
is one line on stderr and exit code 2; a run that fails (a rollout that cannot finish, an
output folder that cannot be written) is one line with the reason and exit code 1; never a
traceback unless `--debug`, and nothing half-written is left behind. The `jaxsnake`
script, `python -m jaxsnake` and `python -m jaxsnake.cli` behave alike.

A process that starts imports JAX (seconds), so the cases of the commands run in processes
forked from one that has imported it, several at a time, and the entry points and --debug
in processes of their own beside them, once for the module. The failing rollouts are tiny
(3 links, 0.5 s, a step budget of 2); a failed optimisation, fit or sweep is checked in
process, with the library call replaced, since their rollouts cost a compilation each.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import xarray as xr

import jaxsnake
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake.commands._common import failure_reason, is_runtime_failure

SCRIPT = shutil.which("jaxsnake") or os.path.join(os.path.dirname(sys.executable), "jaxsnake")
ENTRY_POINTS = {
    "script": [SCRIPT],
    "python -m jaxsnake": [sys.executable, "-m", "jaxsnake"],
    "python -m jaxsnake.cli": [sys.executable, "-m", "jaxsnake.cli"],
}
# A folder name longer than any file system allows (255 bytes): creating it is an OSError.
TOO_LONG = "x" * 300


def tiny(**simulation):
    config = C.default_config()
    config["robot"]["n_links"] = 3
    config["simulation"].update({"t1": 0.5, "n_save": 5, **simulation})
    return config


def with_table(config, name, table):
    config[name] = table
    return config


INPUTS = {
    "run.toml": C.dump_config(tiny()),
    "steps.toml": C.dump_config(tiny(max_steps=2)),
    "fast.toml": C.dump_config(with_table(tiny(), "gait", {"angular_frequency": 1e300})),
    "sweep.toml": C.dump_config(with_table(tiny(), "sweep", {"amplitude": [0.3, 0.5]})),
    "optimise.toml": C.dump_config(
        with_table(tiny(), "optimise", {"t_start": 0.0, "t_end": 0.5, "steps": 1})
    ),
    "fit.toml": C.dump_config(with_table(tiny(), "fit", {"steps": 1})),
    "observed.csv": "t,px,py\n0,0,0\n0.25,0.01,0\n0.5,0.02,0\n",
    "broken.toml": "[robot\nn_links = 3\n",
    "simulate-key.toml": "[robot]\nn_link = 3\n",
    "sweep-key.toml": C.dump_config(with_table(tiny(), "sweep", {"amplitud": [0.3]})),
    "optimise-key.toml": C.dump_config(with_table(tiny(), "optimise", {"stepz": 3})),
    "fit-key.toml": C.dump_config(with_table(tiny(), "fit", {"stepz": 3})),
    "simulate-value.toml": C.dump_config(tiny(t1=-1.0)),
    "sweep-value.toml": C.dump_config(
        with_table(tiny(), "sweep", {"amplitude": {"start": 0.1, "stop": 0.5, "num": 0}})
    ),
    "optimise-value.toml": C.dump_config(
        with_table(tiny(), "optimise", {"t_start": 0.0, "t_end": 9.0})
    ),
    "fit-value.toml": C.dump_config(with_table(tiny(), "fit", {"steps": 0})),
}

FIT_DATA = ["--data", "observed.csv"]


def config_argv(command, config):
    return [command, "--config", config, *(FIT_DATA if command == "fit" else []), "--out", "out"]


# (id, argv, exit code, what the one line on stderr says); `out` is never written.
CASES = [
    # demo has no required option and no configuration
    ("demo-bad-value", ["demo", "--t1", "-1"], 2, "argument --t1: expected a positive number"),
    ("demo-unknown-option", ["demo", "--bogus"], 2, "unrecognized arguments: --bogus"),
    ("demo-failing-run", ["demo", "--n-links", "3", "--out", TOO_LONG], 1, "File name too long"),
    # a missing required option
    ("simulate-missing-option", ["simulate", "--out", "out"], 2, "--config FILE and --out DIR"),
    ("sweep-missing-option", ["sweep", "--out", "out"], 2, "--config FILE and --out DIR"),
    ("optimise-missing-option", ["optimise"], 2, "--out DIR is required"),
    (
        "fit-missing-option",
        ["fit", "--config", "fit.toml", "--out", "out"],
        2,
        "--config FILE, --data CSV and --out DIR",
    ),
    # a bad option value
    ("simulate-bad-value", ["simulate", "--fps", "fast"], 2, "argument --fps: expected a positive"),
    ("sweep-bad-value", ["sweep", "--dpi", "0"], 2, "argument --dpi: expected a positive number"),
    ("optimise-bad-value", ["optimise", "--problem", "G7"], 2, "argument --problem: invalid"),
    ("fit-bad-value", ["fit", "--steps", "two"], 2, "argument --steps: expected a positive"),
    # an unknown command
    ("unknown-command", ["simulat"], 2, "invalid choice: 'simulat'"),
]
for command in ("simulate", "sweep", "optimise", "fit"):
    CASES += [
        (f"{command}-unknown-option", [command, "--bogus"], 2, "unrecognized arguments: --bogus"),
        (
            f"{command}-missing-config",
            config_argv(command, "none.toml"),
            2,
            "none.toml: no such configuration file",
        ),
        (f"{command}-malformed-toml", config_argv(command, "broken.toml"), 2, "not valid TOML"),
    ]
CASES += [
    ("simulate-bad-key", config_argv("simulate", "simulate-key.toml"), 2, "robot.n_link"),
    ("sweep-bad-key", config_argv("sweep", "sweep-key.toml"), 2, "sweep.amplitud"),
    ("optimise-bad-key", config_argv("optimise", "optimise-key.toml"), 2, "optimise.stepz"),
    ("fit-bad-key", config_argv("fit", "fit-key.toml"), 2, "fit.stepz: unknown key"),
    (
        "simulate-bad-value-in-config",
        config_argv("simulate", "simulate-value.toml"),
        2,
        "simulation.t1 must be greater than simulation.t0",
    ),
    ("sweep-bad-value-in-config", config_argv("sweep", "sweep-value.toml"), 2, "num must be"),
    (
        "optimise-bad-value-in-config",
        config_argv("optimise", "optimise-value.toml"),
        2,
        "optimise.t_end must be at most simulation.t1",
    ),
    ("fit-bad-value-in-config", config_argv("fit", "fit-value.toml"), 2, "fit.steps must be"),
    (
        "fit-missing-data",
        ["fit", "--config", "fit.toml", "--data", "none.csv", "--out", "out"],
        2,
        "--data none.csv: no such file",
    ),
    # runs that fail: a rollout that cannot finish, an output folder that cannot be made
    (
        "simulate-failing-run",
        config_argv("simulate", "steps.toml"),
        1,
        "the simulation failed: the maximum number of solver steps was reached",
    ),
    (
        "simulate-failing-run-non-finite",
        config_argv("simulate", "fast.toml"),
        1,
        "the simulation failed: the minimum step size was reached",
    ),
    (
        "sweep-failing-run",
        ["sweep", "--config", "sweep.toml", "--out", TOO_LONG],
        1,
        "File name too long",
    ),
    (
        "optimise-failing-run",
        ["optimise", "--config", "optimise.toml", "--out", TOO_LONG],
        1,
        "File name too long",
    ),
    (
        "fit-failing-run",
        ["fit", "--config", "fit.toml", *FIT_DATA, "--out", TOO_LONG],
        1,
        "File name too long",
    ),
]
# Each entry point, started as a process of its own, with a usage error and a failing run
ENTRY_CASES = [
    ("script", ["simulate", "--out", "out"], 2, "--config FILE and --out DIR"),
    ("script", config_argv("simulate", "steps.toml"), 1, "solver steps was reached"),
    ("python -m jaxsnake", ["sweep", "--out", "out"], 2, "--config FILE and --out DIR"),
    ("python -m jaxsnake", ["sweep", "--config", "sweep.toml", "--out", TOO_LONG], 1, "too long"),
    ("python -m jaxsnake.cli", ["fit", "--bogus"], 2, "unrecognized arguments: --bogus"),
    ("python -m jaxsnake.cli", ["demo", "--n-links", "3", "--out", TOO_LONG], 1, "too long"),
]
ENTRY_IDS = [f"{entry}: {argv[0]} exit {code}" for entry, argv, code, _ in ENTRY_CASES]
# --debug, before or after the command's name: the traceback instead of one line (the
# failing run forked as the cases above, the usage error from the script)
DEBUG_CASES = {
    "debug-failing-run": (
        ["--debug", *config_argv("simulate", "steps.toml")],
        "EquinoxRuntimeError: The maximum number of solver steps was reached",
    ),
    "debug-usage-after-command": (
        [*config_argv("sweep", "broken.toml"), "--debug"],
        "ConfigError: broken.toml: not valid TOML",
    ),
}
FORKED_DEBUG = ("debug-failing-run",)

# Runs the command line once per case, in a process forked from this one, which has
# imported jaxsnake (and JAX) once: each child has its own stdout, stderr and exit status,
# as `jaxsnake` would. Reads [[case id, argv], ...], the log folder and how many children
# to run at a time from stdin; prints {case id: exit status}.
FORKING_RUNNER = """
import json, os, sys, threading, traceback
import jaxsnake.cli

# Forking is safe only while this process runs one thread: importing jaxsnake must not
# start JAX's runtime (each child starts its own).
assert threading.active_count() == 1, "importing jaxsnake started threads; fork is unsafe"
cases, logs, at_once = json.load(sys.stdin)
running, codes = {}, {}


def reap():
    pid, status = os.wait()
    codes[running.pop(pid)] = os.waitstatus_to_exitcode(status)


for case_id, argv in cases:
    while len(running) >= at_once:
        reap()
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:
        for fd, suffix in ((1, "out"), (2, "err")):
            path = os.path.join(logs, case_id + "." + suffix)
            os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
        code = 1
        try:
            code = jaxsnake.cli.main(argv)
        except SystemExit as exit:
            code = exit.code
        except BaseException:  # as the interpreter would report it
            traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code if isinstance(code, int) else 1)  # never back into the loop
    running[pid] = case_id
while running:
    reap()
print(json.dumps(codes))
"""


class Run:
    def __init__(self, returncode: int, stderr: str):
        self.returncode, self.stderr = returncode, stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """`{case id: Run}` for every case, all run in one folder that holds the inputs; and
    that folder. The processes of the entry points and of --debug run beside the forking
    runner."""
    folder = tmp_path_factory.mktemp("misuse")
    logs = tmp_path_factory.mktemp("logs")
    for name, text in INPUTS.items():
        (folder / name).write_text(text)
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    run = functools.partial(
        subprocess.run, capture_output=True, text=True, timeout=300, cwd=folder, env=env
    )
    at_once = max(2, min(4, os.cpu_count() or 2))

    def forked():
        cases = [[case_id, argv] for case_id, argv, _, _ in CASES]
        cases += [[case_id, DEBUG_CASES[case_id][0]] for case_id in FORKED_DEBUG]
        result = run(
            [sys.executable, "-c", FORKING_RUNNER], input=json.dumps([cases, str(logs), at_once])
        )
        assert result.returncode == 0, result.stderr
        codes = json.loads(result.stdout)
        return {k: Run(codes[k], (logs / f"{k}.err").read_text()) for k, _ in cases}

    processes = {
        id_: [*ENTRY_POINTS[entry], *argv]
        for id_, (entry, argv, _, _) in zip(ENTRY_IDS, ENTRY_CASES, strict=True)
    }
    processes.update(
        {k: [SCRIPT, *argv] for k, (argv, _) in DEBUG_CASES.items() if k not in FORKED_DEBUG}
    )
    with ThreadPoolExecutor(max_workers=1 + at_once) as pool:  # the runner waits on its own
        forked_runs = pool.submit(forked)
        results = dict(zip(processes, pool.map(run, processes.values()), strict=True))
        results.update(forked_runs.result())
    return results, folder


def assert_one_line(result, argv, code, phrase):
    report = f"{argv}: exit {result.returncode}\n{result.stderr}"
    assert result.returncode == code, report
    assert "Traceback" not in result.stderr, report
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, report
    command = argv[0] if argv[0] in cli.COMMANDS else None
    assert lines[0].startswith(f"jaxsnake {command}: error: " if command else "jaxsnake: error: ")
    assert phrase in lines[0], report


@pytest.mark.parametrize("case_id, argv, code, phrase", CASES, ids=[case[0] for case in CASES])
def test_misuse_is_one_line_and_an_exit_code(runs, case_id, argv, code, phrase):
    results, _ = runs
    assert_one_line(results[case_id], argv, code, phrase)


@pytest.mark.parametrize(
    "case_id, argv, code, phrase",
    [(case_id, *case[1:]) for case_id, case in zip(ENTRY_IDS, ENTRY_CASES, strict=True)],
    ids=ENTRY_IDS,
)
def test_every_entry_point_reports_in_one_line(runs, case_id, argv, code, phrase):
    results, _ = runs
    assert_one_line(results[case_id], argv, code, phrase)


def test_nothing_is_left_behind(runs):
    _, folder = runs
    assert sorted(os.listdir(folder)) == sorted(INPUTS)  # no out, no temporary folder


@pytest.mark.parametrize("case_id", DEBUG_CASES)
def test_debug_shows_the_traceback(runs, case_id):
    results, _ = runs
    result = results[case_id]
    assert result.returncode == 1, result.stderr
    assert "Traceback (most recent call last)" in result.stderr
    assert DEBUG_CASES[case_id][1] in result.stderr


def test_help_documents_the_exit_codes_and_debug(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--debug" in out
    assert "1 when a run fails" in out and "2 for a usage error" in out


# ----------------------------------------------------------------------------------------
# Failed optimisations, fits and sweeps, in process
# ----------------------------------------------------------------------------------------


def test_a_failed_optimisation_is_one_line(tmp_path, monkeypatch, capsys):
    def fail(*args, **kwargs):
        raise RuntimeError(
            "optimise_gait: every rollout failed (non-finite state or step budget exhausted); "
            "check the bounds, the gains and max_steps"
        )

    monkeypatch.setattr(jaxsnake, "optimise_gait", fail)
    (tmp_path / "optimise.toml").write_text(INPUTS["optimise.toml"])
    argv = ["optimise", "--config", str(tmp_path / "optimise.toml")]
    assert cli.main([*argv, "--out", str(tmp_path / "out")]) == 1
    assert capsys.readouterr().err.splitlines() == [
        "jaxsnake optimise: error: the optimisation failed: every rollout failed (non-finite "
        "state or step budget exhausted); check the bounds, the gains and max_steps"
    ]
    assert sorted(os.listdir(tmp_path)) == ["optimise.toml"]


def test_a_failed_fit_is_one_line(tmp_path, monkeypatch, capsys):
    def fail(*args, **kwargs):
        raise RuntimeError("fit_friction: the rollout failed at coefficients {'ct': 1.0}")

    monkeypatch.setattr(jaxsnake, "fit_friction", fail)
    for name in ("fit.toml", "observed.csv"):
        (tmp_path / name).write_text(INPUTS[name])
    argv = ["fit", "--config", str(tmp_path / "fit.toml")]
    argv += ["--data", str(tmp_path / "observed.csv"), "--out", str(tmp_path / "out")]
    assert cli.main(argv) == 1
    assert capsys.readouterr().err.splitlines() == [
        "jaxsnake fit: error: the fit failed: the rollout failed at coefficients {'ct': 1.0}"
    ]
    assert sorted(os.listdir(tmp_path)) == ["fit.toml", "observed.csv"]


def fake_grid_sweep(success):
    """A `grid_sweep` that returns `success` over two amplitudes, and warns as the real
    one does when rollouts fail."""

    def grid_sweep(*args, out, **kwargs):
        import warnings

        shape = (len(success),)
        values = np.where(success, 0.1, np.nan)
        dataset = xr.Dataset(
            {
                "average_forward_velocity": (("amplitude",), values, {"units": "m/s"}),
                "cost_of_transport": (("amplitude",), values, {"units": "1"}),
                "success": (("amplitude",), np.asarray(success)),
            },
            coords={"amplitude": np.linspace(0.3, 0.5, shape[0])},
        )
        if not all(success):
            warnings.warn(
                "sweep: some rollouts failed\n(on two lines)", RuntimeWarning, stacklevel=2
            )
        dataset.to_netcdf(out)
        return dataset

    return grid_sweep


@pytest.mark.parametrize("success", [[False, False], [True, False]], ids=["all", "some"])
def test_a_sweep_whose_rollouts_fail(success, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(jaxsnake, "grid_sweep", fake_grid_sweep(success))
    (tmp_path / "sweep.toml").write_text(INPUTS["sweep.toml"])
    out = tmp_path / "out"
    argv = ["sweep", "--config", str(tmp_path / "sweep.toml"), "--out", str(out), "--quiet"]
    code = cli.main([*argv, "--dpi", "40"])
    err = capsys.readouterr().err.splitlines()
    if any(success):  # a partial failure is data: one warning line, exit code 0
        assert code == 0
        assert err == ["jaxsnake sweep: warning: sweep: some rollouts failed (on two lines)"]
    else:  # nothing succeeded: the results are written and the run fails
        assert code == 1
        assert len(err) == 1 and err[0].startswith("jaxsnake sweep: error: all 2 rollouts failed")
    assert "sweep.nc" in os.listdir(out)


# ----------------------------------------------------------------------------------------
# The reason of a failed rollout
# ----------------------------------------------------------------------------------------

EQUINOX_ADVICE = (
    "\n\n-------------------\n\nAn error occurred during the runtime of your JAX program.\n\n"
    "1) Setting the environment variable `EQX_ON_ERROR=breakpoint` is usually the most useful"
)


@pytest.mark.parametrize(
    "message, reason",
    [
        (  # equinox's own error, as raised on the host
            "Above is the stack outside of JIT. Below is the stack inside of JIT:\n"
            '  File "x.py", line 1, in f\n    diffeqsolve(...)\n\n'
            "equinox.EquinoxRuntimeError: The maximum number of solver steps was reached. "
            "Try increasing `max_steps`." + EQUINOX_ADVICE,
            "the maximum number of solver steps was reached",
        ),
        (  # XLA's, carrying equinox's message from a host callback
            "INTERNAL: Generated function failed: CpuCallback error: RuntimeError: The maximum "
            "number of solver steps was reached. Try increasing `max_steps`.",
            "the maximum number of solver steps was reached",
        ),
        (  # the check of simulate, with advice of its own
            "Above is the stack outside of JIT.\n\nequinox.EquinoxRuntimeError: simulate: the "
            "state became non-finite (NaN or inf) during the rollout; check the gains"
            + EQUINOX_ADVICE,
            "the state became non-finite (NaN or inf) during the rollout; check the gains",
        ),
        (
            "RESOURCE_EXHAUSTED: Out of memory while allocating.\ndetails",
            "RESOURCE_EXHAUSTED: Out of memory while allocating",
        ),
        ("", "RuntimeError"),
    ],
    ids=["equinox", "xla-callback", "own-check", "other", "empty"],
)
def test_failure_reason(message, reason):
    assert failure_reason(RuntimeError(message)) == reason


def test_runtime_failures_are_told_from_bugs():
    import equinox as eqx

    assert is_runtime_failure(eqx.EquinoxRuntimeError("x"))
    assert not is_runtime_failure(RuntimeError("x"))
    assert not is_runtime_failure(ValueError("x"))
