r"""Large robots: the cost of the closed loop, and of a whole `jaxsnake simulate`, as N grows.

Two questions.

- **Where do the O(N) products beat the dense ones?** The products with K, K^T and V of
  (2.11)-(2.14) and (2.34) are either dense products with the cached N x N matrices or
  passes along the chain (cumulative sums) that never build one; jaxsnake picks the form by
  N (`kinematics.DENSE_PRODUCT_MAX_LINKS`). The engine's vector field (the closed loop under
  `LinearisingPD` (2.45) and its work quadratures, W's robot and gaits with N links) is
  timed in both forms for each N and batch size B: the least process CPU time per
  evaluation over several runs of many evaluations, after a warm-up.
- **Does a robot of 100 000 links simply run?** `jaxsnake simulate` on the default
  configuration with `n_links = N` and `t1 = 0.5` s, `--no-animation`, each N in a new
  process: its wall time (start-up and compilation included), the time it reports for the
  rollout, and its peak resident set (the process's own `ru_maxrss`).

Writes `benchmarks/results/large-robots.{json,md}` (``--quick``: ``large-robots-quick.*``),
atomically.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)
from benchmarks.workload import (  # noqa: E402
    broadcast_leaves,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    product_form,
    vector_field,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")

FULL = dict(
    field_n=(10, 32, 64, 100, 300, 1000),
    field_b=(1, 64, 1024),
    command_n=(3000, 100_000),
    command_t1=0.5,
)
QUICK = dict(field_n=(10, 100), field_b=(1, 64), command_n=(3000,), command_t1=0.5)

# The child process: the simulate command, then its own peak resident set on stdout.
CHILD = """
import resource, sys
from jaxsnake.cli import main
code = main(sys.argv[1:])
print("peak_rss_kib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
sys.exit(code)
"""


def _batch(tree, batch: int):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,)), tree)


def time_vector_field(n: int, batch: int, form: str, *, evaluations: int, repeats: int = 5):
    """CPU seconds per evaluation of the engine's vector field in the given form."""
    rng = np.random.default_rng(n)
    robot = _batch(make_robot(n), batch)
    ctrl = _batch(controller(), batch)
    gait = broadcast_leaves(make_gait(draw_parameters(batch)), batch)
    state = np.concatenate(
        [0.3 * rng.normal(size=(n, batch)), rng.normal(size=(2, batch))]
        + [rng.normal(size=(n + 2, batch)), np.zeros((2, batch))]
    )
    y = jnp.asarray(state)
    with product_form(form):
        field = jax.jit(lambda y: vector_field(robot, gait, ctrl, 0.3, y))
        field(y).block_until_ready()
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(evaluations):
            out = field(y)
        out.block_until_ready()
        best = min(best, (time.process_time() - start) / evaluations)
    return best


def run_command(n: int, t1: float) -> dict:
    """`jaxsnake simulate` for an N-link robot in a new process: times and peak memory."""
    from jaxsnake.config import default_config, dump_config

    config = default_config()
    config["robot"]["n_links"] = n
    config["simulation"]["t1"] = t1
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "large.toml")
        with open(path, "w") as file:
            file.write(dump_config(config))
        argv = ["simulate", "--config", path, "--out", os.path.join(folder, "out")]
        start = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-c", CHILD, *argv, "--no-animation"],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"simulate with N = {n} failed:\n{done.stdout}\n{done.stderr}")
    rollout = re.search(r"done in ([0-9.]+) s \((\d+) solver steps", done.stdout)
    rss = re.search(r"peak_rss_kib (\d+)", done.stdout)
    speed = re.search(r"average forward velocity\s+(\S+)", done.stdout)
    return {
        "n_links": n,
        "t1": t1,
        "wall_s": wall,
        "rollout_s": float(rollout.group(1)),
        "steps": int(rollout.group(2)),
        "peak_rss_gib": int(rss.group(1)) / 2**20,
        "average_forward_velocity": float(speed.group(1)),
    }


def report(results: dict) -> str:
    machine = results["machine"]
    field = results["vector_field"]
    rows = [
        [r["n_links"], r["batch"], r["dense_us"], r["linear_us"], r["dense_us"] / r["linear_us"]]
        for r in field
    ]
    command = [
        [r["n_links"], r["t1"], r["steps"], r["rollout_s"], r["wall_s"], r["peak_rss_gib"]]
        for r in results["command"]
    ]
    return "\n".join(
        [
            "# Large robots",
            "",
            f"{machine['cpu_model']}, {machine['cpu_count']} cores, JAX {machine['jax']}, "
            f"float64; load average at start {machine['load_average']}.",
            "",
            "## The engine's vector field, dense and O(N) products",
            "",
            "CPU µs per evaluation (least of several runs), W's robot and gaits with N links, "
            f"B rollouts. jaxsnake uses the dense form up to {results['dense_max_links']} links.",
            "",
            markdown_table(
                ["N", "B", "dense µs", "O(N) µs", "dense / O(N)"],
                rows,
            ),
            "",
            "## `jaxsnake simulate`, default configuration with N links, --no-animation",
            "",
            "Each N in a new process; the wall time includes start-up, compilation, the "
            "pictures and the files; the rollout time is what the command reports "
            "(compilation included); the peak resident set is the process's own.",
            "",
            markdown_table(
                ["N", "t1 (s)", "steps", "rollout s", "wall s", "peak RSS (GiB)"], command
            ),
            "",
        ]
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    from jaxsnake import kinematics

    results = {"machine": machine_info(), "config": cfg}
    results["dense_max_links"] = kinematics.DENSE_PRODUCT_MAX_LINKS
    results["vector_field"] = []
    for n in cfg["field_n"]:
        for batch in cfg["field_b"]:
            evaluations = max(20, int(3e6 / (n * max(batch, 64))))
            times = {
                form: 1e6 * time_vector_field(n, batch, form, evaluations=evaluations)
                for form in ("dense", "linear")
            }
            row = {"n_links": n, "batch": batch, **{f"{k}_us": v for k, v in times.items()}}
            results["vector_field"].append(row)
            log(f"vector field N={n:<5d} B={batch:<5d} dense {times['dense']:9.1f} µs, "
                f"O(N) {times['linear']:9.1f} µs")  # fmt: skip
    results["command"] = []
    for n in cfg["command_n"]:
        row = run_command(n, cfg["command_t1"])
        results["command"].append(row)
        log(f"simulate N={n}: {row['wall_s']:.1f} s wall, rollout {row['rollout_s']:.1f} s, "
            f"peak RSS {row['peak_rss_gib']:.2f} GiB")  # fmt: skip
    stem = "large-robots-quick" if args.quick else "large-robots"
    atomic_write_json(os.path.join(RESULTS, stem + ".json"), results)
    atomic_write_text(os.path.join(RESULTS, stem + ".md"), report(results))
    log(f"Results: benchmarks/results/{stem}.json (.md)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
