"""Sweeps under faults: a process killed part-way, damaged checkpoint files, and one
sweep split over two processes joined by `jax.distributed`.

Every test uses a small problem (three links, eight rollouts, one second) in chunks of
two, so that there are several chunks to lose or to damage. The subprocesses import this
module for the problem, run under a timeout and are killed if the test fails.
"""

from __future__ import annotations

import importlib
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake import _files

sweep_module = importlib.import_module("jaxsnake._sweep")
checkpoints = importlib.import_module("jaxsnake._checkpoints")

N = 3
B = 8
T1 = 1.0
TS = np.linspace(0.0, T1, 3)
CHUNK = 2  # four chunks of two rollouts
N_CHUNKS = B // CHUNK
TOL = dict(rtol=1e-8, atol=1e-10)
HERE = os.path.dirname(os.path.abspath(__file__))
SUBPROCESS_TIMEOUT = 180  # seconds; a run takes a few


def problem(amplitude_scale: float = 1.0):
    robot = js.SnakeRobot(N, 0.25, 1.3, js.ViscousFriction(0.5, jnp.linspace(3.0, 8.0, B)))
    gait = js.LateralUndulation(
        amplitude_scale * jnp.linspace(0.2, 0.6, B), jnp.linspace(1.5, 3.0, B), 0.5
    )
    return robot, gait, js.LinearisingPD(20.0, 5.0)


def run_sweep(checkpoint_dir=None, amplitude_scale: float = 1.0):
    return js.sweep(
        *problem(amplitude_scale),
        T1,
        ts=TS,
        chunk_size=CHUNK,
        checkpoint_dir=checkpoint_dir,
        **TOL,
    )


def outputs(trajectory) -> dict[str, np.ndarray]:
    return {name: np.asarray(getattr(trajectory, name)) for name in checkpoints.OUTPUTS}


def assert_identical(trajectory, expected: dict[str, np.ndarray]):
    for name, value in outputs(trajectory).items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name)


def chunk_files(checkpoint_dir) -> list:
    return sorted(checkpoint_dir.glob("sweep-*/chunk-*.npz"))


def count_computed_chunks(monkeypatch) -> list:
    """Record every chunk the sweep computes (rather than loads)."""
    computed = []
    compute = sweep_module._compute_chunk

    def counting(args, **kwargs):
        computed.append(args)
        return compute(args, **kwargs)

    monkeypatch.setattr(sweep_module, "_compute_chunk", counting)
    return computed


def subprocess_env() -> dict[str, str]:
    """This process's environment, with one host device per process."""
    env = dict(os.environ)
    flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = flags.strip()
    return env


def stop(process: subprocess.Popen):
    if process.poll() is None:
        process.kill()
    process.wait(timeout=30)


@pytest.fixture(scope="module")
def uninterrupted():
    return outputs(run_sweep())


# ----------------------------------------------------------------------------------------
# A process killed part-way
# ----------------------------------------------------------------------------------------

KILLED_SCRIPT = textwrap.dedent(
    """
    import importlib
    import sys
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, sys.argv[2])
    import test_faults as t

    sweep_module = importlib.import_module("jaxsnake._sweep")
    compute = sweep_module._compute_chunk
    calls = []

    def stall_from_the_third_chunk(args, **kwargs):
        calls.append(None)
        if len(calls) > 2:
            time.sleep(600)  # the test kills this process here
        return compute(args, **kwargs)

    sweep_module._compute_chunk = stall_from_the_third_chunk
    t.run_sweep(sys.argv[1])
    """
)


def test_sweep_killed_part_way_resumes_exactly(tmp_path, monkeypatch, uninterrupted):
    checkpoint_dir = tmp_path / "checkpoints"
    log = tmp_path / "killed.log"
    with open(log, "w") as output:
        process = subprocess.Popen(
            [sys.executable, "-c", KILLED_SCRIPT, str(checkpoint_dir), HERE],
            env=subprocess_env(),
            stdout=output,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + SUBPROCESS_TIMEOUT
        while len(chunk_files(checkpoint_dir)) < 2:
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "no chunk written in time\n" + log.read_text()
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=30) == -signal.SIGKILL
    finally:
        stop(process)
    written = chunk_files(checkpoint_dir)
    assert [f.name for f in written] == ["chunk-000000.npz", "chunk-000001.npz"]
    # A write the kill cut short leaves its temporary file, named by its owner; one of a
    # process that still runs (this test's parent) must be left alone.
    folder = written[0].parent
    host = _files._host()
    killed_write = folder / f".chunk-000002.{host}-{process.pid}.abc123.tmp.npz"
    live_write = folder / f".chunk-000003.{host}-{os.getppid()}.def456.tmp.npz"
    for path in (killed_write, live_write):
        path.write_bytes(b"half a chunk")

    computed = count_computed_chunks(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the files written are all sound
        resumed = run_sweep(checkpoint_dir)
    assert len(computed) == N_CHUNKS - len(written)
    assert len(chunk_files(checkpoint_dir)) == N_CHUNKS
    assert_identical(resumed, uninterrupted)
    assert not killed_write.exists() and live_write.exists()


# ----------------------------------------------------------------------------------------
# Damaged checkpoint files
# ----------------------------------------------------------------------------------------


def names_in_order(*paths) -> str:
    """A pattern matching a message that names every one of `paths`, in this order."""
    return "(?s)" + ".*".join(re.escape(str(path)) for path in paths)


def resume_with_one_warning(checkpoint_dir, monkeypatch, damaged):
    """Resume the sweep in `checkpoint_dir`: it warns once, naming every `damaged` file,
    and computes exactly those chunks again."""
    computed = count_computed_chunks(monkeypatch)
    with pytest.warns(RuntimeWarning, match=names_in_order(*damaged)) as record:
        resumed = run_sweep(checkpoint_dir)
    messages = [str(w.message) for w in record if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1, messages
    assert "recomputed" in messages[0]
    assert len(computed) == len(damaged)
    # The chunks were rewritten: the next run loads every one, silently.
    computed.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        again = run_sweep(checkpoint_dir)
    assert computed == []
    return resumed, again, messages[0]


def test_unreadable_and_foreign_chunks_are_recomputed(tmp_path, monkeypatch, uninterrupted):
    checkpoint_dir, elsewhere = tmp_path / "checkpoints", tmp_path / "elsewhere"
    run_sweep(checkpoint_dir)
    run_sweep(elsewhere, amplitude_scale=1.1)
    files = chunk_files(checkpoint_dir)
    assert len(files) == N_CHUNKS
    truncated, junk, foreign = files[1], files[2], files[3]
    whole = truncated.read_bytes()
    truncated.write_bytes(whole[: len(whole) // 2])
    junk.write_bytes(b"\x00junk\xff" * 200)
    # A sound chunk of another sweep, of the same shapes, in this sweep's folder.
    foreign.write_bytes(chunk_files(elsewhere)[3].read_bytes())

    resumed, again, message = resume_with_one_warning(
        checkpoint_dir, monkeypatch, [truncated, junk, foreign]
    )
    assert "unreadable" in message and "another sweep" in message
    assert_identical(resumed, uninterrupted)
    assert_identical(again, uninterrupted)


def test_tampered_and_misshapen_chunks_are_recomputed(tmp_path, monkeypatch, uninterrupted):
    checkpoint_dir = tmp_path / "checkpoints"
    run_sweep(checkpoint_dir)
    files = chunk_files(checkpoint_dir)
    tampered, old_layout, misshapen = files[0], files[1], files[3]

    def contents(path):
        with np.load(path) as data:
            return {name: np.array(data[name]) for name in data.files}

    # A whole zip archive whose arrays no longer match the checksum stored with them.
    changed = contents(tampered)
    changed["x"][0, -1, 0] += 1e-3
    np.savez(tampered, **changed)
    # The arrays alone, as chunk files of the previous layout held them.
    np.savez(old_layout, **{name: contents(old_layout)[name] for name in checkpoints.OUTPUTS})
    # Sealed with this sweep's key, but holding one rollout where the last chunk has two.
    key = str(contents(misshapen)["sweep_key"])
    one = {name: contents(misshapen)[name][:1] for name in checkpoints.OUTPUTS}
    checkpoints.write_chunk(str(misshapen), checkpoints.seal(one, key))

    resumed, again, message = resume_with_one_warning(
        checkpoint_dir, monkeypatch, [tampered, old_layout, misshapen]
    )
    assert "checksum" in message and "wrong shapes" in message
    assert_identical(resumed, uninterrupted)
    assert_identical(again, uninterrupted)


# ----------------------------------------------------------------------------------------
# Two processes joined by jax.distributed
# ----------------------------------------------------------------------------------------

DISTRIBUTED_SCRIPT = textwrap.dedent(
    """
    import functools
    import sys

    import jax

    out, here, port, checkpoint_dir = sys.argv[1:5]
    process_id = int(sys.argv[5])
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # Gloo listens on the address the host name resolves to; keep it on loopback.
    from jax._src import xla_bridge

    xla_bridge._jax.make_gloo_tcp_collectives = functools.partial(
        xla_bridge._jax.make_gloo_tcp_collectives, hostname="127.0.0.1"
    )
    jax.distributed.initialize(
        coordinator_address=f"127.0.0.1:{port}",
        coordinator_bind_address=f"127.0.0.1:{port}",
        num_processes=2,
        process_id=process_id,
        initialization_timeout=120,
    )
    assert (jax.process_count(), jax.device_count(), jax.local_device_count()) == (2, 2, 1)
    import numpy as np

    sys.path.insert(0, here)
    import test_faults as t

    trajectory = t.run_sweep(checkpoint_dir)
    np.savez(out, **t.outputs(trajectory))
    jax.distributed.shutdown()
    """
)


def free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_agree_with_one(tmp_path, monkeypatch, uninterrupted):
    checkpoint_dir = tmp_path / "checkpoints"
    port = free_loopback_port()
    processes, logs = [], []
    try:
        for process_id in range(2):
            logs.append(tmp_path / f"process-{process_id}.log")
            with open(logs[-1], "w") as output:
                command = [
                    *(sys.executable, "-c", DISTRIBUTED_SCRIPT),
                    *(str(tmp_path / f"process-{process_id}.npz"), HERE, str(port)),
                    *(str(checkpoint_dir), str(process_id)),
                ]
                processes.append(
                    subprocess.Popen(
                        command, env=subprocess_env(), stdout=output, stderr=subprocess.STDOUT
                    )
                )
        deadline = time.monotonic() + SUBPROCESS_TIMEOUT
        for process in processes:
            try:
                process.wait(timeout=max(deadline - time.monotonic(), 1))
            except subprocess.TimeoutExpired:
                pytest.fail("timed out\n" + "\n".join(log.read_text() for log in logs))
        report = "\n".join(log.read_text() for log in logs)
        assert [process.returncode for process in processes] == [0, 0], report
    finally:
        for process in processes:
            stop(process)

    results = []
    for process_id in range(2):
        with np.load(tmp_path / f"process-{process_id}.npz") as data:
            results.append({name: data[name] for name in data.files})
    # Every process returns the whole sweep, gathered from both.
    for name in checkpoints.OUTPUTS:
        np.testing.assert_array_equal(results[0][name], results[1][name], err_msg=name)
    two = results[0]
    np.testing.assert_array_equal(two["success"], np.ones(B, bool))
    # Each device integrates its half of a chunk as a system of its own, so the adaptive
    # steps differ from those of the chunk integrated whole and the two agree to the
    # accuracy the tolerances buy rather than bitwise. Each result's global error is the
    # local tolerances (rtol, atol) accumulated over the steps of a stable, damped system;
    # a thousand times the local tolerances bounds the sum of both errors with a wide
    # margin, as in test_sweep.py's two-device check.
    for name in ("x", "u", "work"):
        np.testing.assert_allclose(
            two[name], uninterrupted[name], rtol=1e3 * TOL["rtol"], atol=1e3 * TOL["atol"]
        )
    # |u phi_dot| has kinks where a joint's power changes sign, and its quadrature is held
    # to 2e-3 of its final value (test_simulate.py), so two step sequences agree to twice that.
    np.testing.assert_allclose(
        two["absolute_work"],
        uninterrupted["absolute_work"],
        atol=4e-3 * uninterrupted["absolute_work"].max(),
    )
    np.testing.assert_array_equal(two["period"], uninterrupted["period"])

    # Both processes wrote the same sound chunks into the shared folder: a single process
    # resumes from them without computing anything and returns the two processes' result.
    assert len(chunk_files(checkpoint_dir)) == N_CHUNKS
    computed = count_computed_chunks(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        resumed = run_sweep(checkpoint_dir)
    assert computed == []
    assert_identical(resumed, two)
