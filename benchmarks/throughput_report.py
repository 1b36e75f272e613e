"""The throughput benchmark's report: the JSON of every figure, a Markdown table (with the
scaling and profile tables beneath it), the plots, and the summary printed at the end.

Every file goes to `benchmarks/results/` atomically (a temporary file, then a rename).
"""

from __future__ import annotations

import os

from benchmarks._util import (
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    log,
    markdown_table,
)
from benchmarks.workload import default_solver_name

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def ratio(a, b):
    """a / b, or None when either is missing or b is zero."""
    if a is None or b is None or not b:
        return None
    return a / b


HEADERS = [
    "what",
    "wall ms / rollout",
    "CPU ms / rollout",
    "compile s",
    "÷ jaxsnake (wall)",
    "÷ jaxsnake (CPU)",
    "target",
    "notes",
]


def summary_rows(results: dict) -> list[list]:
    """The rows of the main table, one per timed program (`HEADERS` names the columns)."""
    rows = []
    jx = results.get("jaxsnake")
    base_wall = jx["wall_ms"] if jx else None
    base_cpu = jx["cpu_ms"] if jx else None
    if jx:
        rows.append(
            [
                f"jaxsnake.sweep, W (B={jx['batch']}, engine {jx.get('engine')})",
                jx["wall_ms"], jx["cpu_ms"], jx["compile_s"], 1.0, 1.0, "–",
                f"max error {jx['accuracy']['max_error_m']:.1e} m "
                f"({'meets' if jx['accuracy']['met'] else 'misses'} 1e-5 m); "
                f"steps mean {jx.get('steps_mean', 0):.0f}, max {jx.get('steps_max')}",
            ]
        )  # fmt: skip
        for engine, v in jx.get("engines", {}).items():
            if engine == str(jx.get("engine")):
                continue
            rows.append(
                [
                    f"jaxsnake.sweep, W (B={jx['batch']}, engine {engine})",
                    v["wall_ms"], v["cpu_ms"], v["compile_s"],
                    ratio(v["wall_ms"], base_wall), ratio(v["cpu_ms"], base_cpu), "–",
                    f"steps mean {v['steps_mean']:.0f}, max {v['steps_max']}",
                ]
            )  # fmt: skip
    np_ = results.get("numpy")
    if np_:
        r_w, r_c = ratio(np_["wall_ms"], base_wall), ratio(np_["cpu_ms"], base_cpu)
        rows.append(
            [
                f"NumPy + solve_ivp RK45 ({np_['subset']} rollouts)",
                np_["wall_ms"], np_["cpu_ms"], None, r_w, r_c,
                "≥ 100x (wall): " + ("met" if r_w and r_w >= 100 else "not met"),
                f"max diff from jaxsnake {np_.get('max_difference_from_jaxsnake_m', float('nan')):.1e} m",
            ]
        )  # fmt: skip
    mj = results.get("mujoco")
    if mj:
        for label, name in (
            ("largest_stable_dt", "largest stable dt"),
            ("one_percent_dt", "dt within 1 %"),
        ):
            t = mj["timings"][label]
            r_w, r_c = ratio(t["wall_ms"], base_wall), ratio(t["cpu_ms"], base_cpu)
            rows.append(
                [
                    f"MuJoCo rollout, {name} = {t['dt']:g} s (B={t['batch']}, 2 threads)",
                    t["wall_ms"], t["cpu_ms"], None, r_w, r_c,
                    "≥ 20x (wall): " + ("met" if r_w and r_w >= 20 else "not met"),
                    f"{t['nstep']} steps, {t['unstable_rollouts']} unstable",
                ]
            )  # fmt: skip
    rows += _mujoco_contact_rows(results.get("mujoco_contact"))
    vm = results.get("vmap")
    if vm:
        rows.append(
            [
                f"jit(vmap(simulate)) (B={vm['batch']})",
                vm["wall_ms"], vm["cpu_ms"], vm["compile_s"],
                ratio(vm["wall_ms"], base_wall), ratio(vm["cpu_ms"], base_cpu), "–",
                f"steps max {vm['steps_max']}, mean {vm['steps_mean']:.0f}",
            ]
        )  # fmt: skip
    gr = results.get("gradient")
    if gr:
        rows.append(
            [
                f"value_and_grad, mean forward velocity (B={gr['batch']}, {gr['parameters']} params)",
                gr["value_and_grad"]["wall_ms"], gr["value_and_grad"]["cpu_ms"],
                gr["value_and_grad"]["compile_s"], None, None,
                f"≤ 3x forward: {'met' if gr['met'] else 'not met'}",
                f"grad/forward = {gr['ratio_wall']:.2f} wall, {gr['ratio_cpu']:.2f} CPU",
            ]
        )  # fmt: skip
        if "forward_over_sweep_cpu" in gr:
            met = gr["forward_over_sweep_cpu"] <= gr["target_forward_over_sweep"]
            rows.append(
                [
                    f"simulate on a batch, forward (B={gr['batch']})",
                    gr["forward"]["wall_ms"], gr["forward"]["cpu_ms"], gr["forward"]["compile_s"],
                    None, None, f"≤ 1.5x sweep: {'met' if met else 'not met'}",
                    f"forward / sweep = {gr['forward_over_sweep_wall']:.2f} wall, "
                    f"{gr['forward_over_sweep_cpu']:.2f} CPU",
                ]
            )  # fmt: skip
    cs = results.get("coldstart")
    if cs:
        if "wall_median_s" in cs:
            rows.append(
                [
                    "`jaxsnake demo`, new process", 1e3 * cs["wall_median_s"], None, None,
                    None, None, f"< 20 s: {'met' if cs['met'] else 'not met'}",
                    f"{cs['wall_median_s']:.1f} s",
                ]
            )  # fmt: skip
        else:
            rows.append(["`jaxsnake demo`", None, None, None, None, None, "–",
                         cs.get("skipped") or cs.get("failed")])  # fmt: skip
    co = results.get("coulomb")
    if co:
        for label in ("default_solver", "implicit", "other_engine"):
            e = co.get(label)
            if e:
                rows.append(
                    [
                        f"Coulomb (smoothing 1e-3), {e['solver']}, engine {e.get('engine')} "
                        f"(B={e['batch']}, t1={co['t1']:g} s)",
                        e["wall_ms"], e["cpu_ms"], e["compile_s"], None, None,
                        f"≤ 10x viscous: {'met' if e['met'] else 'not met'}",
                        f"{e['cost_ratio_to_viscous_cpu']:.1f}x viscous (CPU), "
                        f"max error {e['max_error_vs_reference_m']:.1e} m",
                    ]
                )  # fmt: skip
    rows += _exact_friction_rows(results.get("exact_friction"))
    return rows


def _exact_friction_rows(ex: dict | None) -> list[list]:
    """The `exact_friction` section's rows: WC and WD against W on the same rollouts."""
    if not ex:
        return []
    rows = [
        [
            f"jaxsnake.sweep, W on the exact-friction rollouts (B={ex['batch']}, t1={ex['t1']:g} s)",
            ex["viscous"]["wall_ms"], ex["viscous"]["cpu_ms"], ex["viscous"]["compile_s"],
            None, None, "–", "the WC and WD rows are compared with this row",
        ]
    ]  # fmt: skip
    for name, target in (("WC", "0.3 %"), ("WD", "1e-4 m/s + 0.3 %")):
        e = ex.get(name)
        if not e:
            continue
        rows.append(
            [
                f"jaxsnake.sweep, {name} ({e['friction']}, {e['solver']}; B={ex['batch']})",
                e["wall_ms"], e["cpu_ms"], e["compile_s"], None, None,
                f"≤ 10x W: {'met' if e['cost_met'] else 'not met'}; "
                f"velocity within {target}: {'met' if e['accuracy_met'] else 'not met'}",
                f"{e['cost_ratio_to_W_cpu']:.1f}x W (CPU), {e['cost_ratio_to_W_wall']:.1f}x (wall); "
                f"{e['steps_max']} steps; average forward velocity within "
                f"{e['max_relative_error']:.2%} of the eps -> 0 limit on "
                f"{ex['reference_checked_on']} rollouts (limit uncertain by "
                f"{e['max_reference_uncertainty_relative']:.2%})",
            ]
        )  # fmt: skip
    g = ex.get("WC_gradient")
    if g:
        rows.append(
            [
                f"value_and_grad through simulate, WC (B={g['batch']})",
                g["gradient"]["wall_ms"], g["gradient"]["cpu_ms"], g["gradient"]["compile_s"],
                None, None, "–",
                f"grad/forward = {g['ratio_cpu']:.2f} CPU, {g['ratio_wall']:.2f} wall; "
                f"finite difference agrees to {g['fd_relative_error']:.1e}",
            ]
        )  # fmt: skip
    return rows


def _mujoco_contact_rows(mc: dict | None) -> list[list]:
    """The `mujoco_contact` section's rows: jaxsnake on WC, and MuJoCo on a plane, whose
    ratios are to jaxsnake on WC (not to W's row)."""
    if not mc:
        return []
    jx, t = mc["jaxsnake"], mc["timing"]
    smoothing = mc["friction"]["jaxsnake_smoothing_m_s"]
    law = "exact" if smoothing is None else f"smoothing {smoothing:g}"
    target = mc["target_ratio"]
    met = lambda r: f"≥ {target:g}x WC (wall): " + ("met" if r >= target else "not met")
    motion = lambda c: (
        f"forward speed {c['speed_ratio_median']:.2f}x jaxsnake's "
        f"[{c['speed_ratio_min']:.2f}, {c['speed_ratio_max']:.2f}], "
        f"same direction: {'yes' if c['same_direction_all'] else 'no'}"
    )
    comparison = mc["comparison_with_jaxsnake"]
    rows = [
        [
            f"jaxsnake.sweep, WC (Coulomb, {law}; B={jx['batch']}, t1={mc['t1']:g} s)",
            jx["wall_ms"], jx["cpu_ms"], jx["compile_s"], None, None, "–",
            f"steps mean {jx['steps_mean']:.0f}, max {jx['steps_max']}; "
            "the MuJoCo-on-a-plane rows are divided by this row",
        ],
        [
            f"MuJoCo on a plane, dt within 1 % = {t['dt']:g} s (B={t['batch']}, 2 threads)",
            t["wall_ms"], t["cpu_ms"], None,
            t["jaxsnake_speedup_wall"], t["jaxsnake_speedup_cpu"],
            met(t["jaxsnake_speedup_wall"]),
            f"{mc['model']['cone']} cone, Newton; {t['nstep']} steps, "
            f"{t['unstable_rollouts']} unstable; {motion(comparison['one_percent_dt'])}",
        ],
    ]  # fmt: skip
    for label, name in (
        ("cg_solver_tolerance_1e-6", "CG solver, tolerance 1e-6"),
        ("pyramidal_cone", "pyramidal cone"),
    ):
        v = mc["variants"].get(label)
        if v:
            rows.append(
                [
                    f"MuJoCo on a plane, {name} (same dt)",
                    v["scaled_wall_ms"], v["scaled_cpu_ms"], None,
                    v["jaxsnake_speedup_wall"], v["jaxsnake_speedup_cpu"],
                    met(v["jaxsnake_speedup_wall"]),
                    f"{v['cost_over_baseline_cpu']:.2f}x the CPU time of the dt-within-1 % "
                    f"row on the probe rollouts; {motion(comparison[label])}",
                ]
            )  # fmt: skip
    return rows


def scaling_table(results) -> str:
    sc = results.get("scaling")
    if not sc:
        return ""
    rows = [
        [
            r["n_links"], r["batch"], r["t1"], r["steps"], r["compile_s"],
            r["wall_us_per_rollout_per_sim_s"], r["cpu_us_per_rollout_per_sim_s"],
            r["cpu_us_per_rollout_step"],
            r.get("memory_mib_per_rollout"),
        ]
        for r in sc["rows"]
    ]  # fmt: skip
    table = markdown_table(
        ["N", "B", "t1 (s)", "steps", "compile s", "wall µs / rollout / sim s",
         "CPU µs / rollout / sim s", "CPU µs / rollout / step", "MiB / rollout"],
        rows,
    )  # fmt: skip
    exps = ", ".join(
        f"B={b}: N^{e['per_sim_second']:.2f} per sim s (N^{e['per_step']:.2f} per step"
        + (f", N^{e['memory']:.2f} in memory)" if "memory" in e else ")")
        for b, e in sc["exponent_in_N_for_N_ge_10"].items()
    )
    return table + f"\n\nFitted growth in N (N ≥ 10): {exps}.\n\n{sc['note']}.\n"


def profile_table(profile: dict) -> str:
    """The profile section's figures as a Markdown table (every one is in the JSON too)."""
    rows = []
    trig = profile.get("trig_micro", {})
    for name, key in (
        ("XLA", "xla_sin_plus_cos_ns_per_element_cpu"),
        ("jaxsnake's polynomial", "polynomial_sin_plus_cos_ns_per_element_cpu"),
        ("NumPy", "numpy_sin_plus_cos_ns_per_element_cpu"),
    ):
        if key in trig:
            rows.append([f"float64 sin + cos, {name}", f"{trig[key]:.2f} ns CPU per element"])
    if "polynomial_max_abs_error" in trig:
        rows.append(
            ["polynomial sin/cos, max error vs NumPy", f"{trig['polynomial_max_abs_error']:.1e}"]
        )
    if "steps_alone_mean" in profile:
        rows.append(
            [f"steps of W's rollouts alone ({profile.get('steps_alone_rollouts', 64)})",
             f"mean {profile['steps_alone_mean']:.0f}, max {profile['steps_alone_max']}"]
        )  # fmt: skip
    for engine, (mean, largest) in profile.get("steps_in_sweep", {}).items():
        rows.append([f"steps in `sweep`, engine {engine}", f"mean {mean:.0f}, max {largest}"])
    fresh = profile.get("fresh_process", {})
    if "failed" in fresh:
        rows.append(["new process", "failed: " + fresh["failed"].splitlines()[-1][:120]])
    elif fresh:
        b = fresh["batch"]
        ops = fresh["trig_in_compiled_vector_field"]
        rows += [
            [f"vector field, batch-minor (B = {b})",
             f"{fresh['vector_field_ns_per_rollout_eval_cpu']:.0f} ns CPU per rollout per "
             f"evaluation; XLA sine / cosine ops in it: {ops['sine']} / {ops['cosine']}"],
            [f"W as one system (B = {b}, one device)",
             f"{fresh['engine']['cpu_ms']:.3f} ms CPU per rollout, {fresh['engine']['steps']} steps"],
        ]  # fmt: skip
        if "sweep_default_engine" in fresh:
            sw = fresh["sweep_default_engine"]
            rows.append(
                [f"W through `sweep` (B = {b})",
                 f"{sw['wall_ms']:.3f} ms wall, {sw['cpu_ms']:.3f} ms CPU per rollout"]
            )  # fmt: skip
        if "gradient" in fresh:
            g = fresh["gradient"]
            rows.append(
                [f"gradient / forward (B = {g['batch']})",
                 f"{g['ratio_cpu']:.2f} CPU, {g['ratio_wall']:.2f} wall"]
            )  # fmt: skip
    for devices in (1, 2):
        worker = profile.get(f"sweep_{devices}_devices")
        if worker and "failed" not in worker:
            rows.append(
                [f"W through `sweep` on {devices} host device(s) (B = {worker['batch']})",
                 f"{worker['wall_ms']:.3f} ms wall, {worker['cpu_ms']:.3f} ms CPU per rollout"]
            )  # fmt: skip
    return markdown_table(["what", "measured"], rows)


def write_report(results: dict, stem: str) -> None:
    """Write `results/<stem>.json`, `<stem>.md` and the plots of what `results` holds."""
    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_json(os.path.join(RESULTS, stem + ".json"), results)
    m = results["machine"]
    lines = [
        f"# jaxsnake throughput ({results['mode']} run)",
        "",
        f"Machine: {m['cpu_model']}, {m['cpu_count']} cores ({m['platform']}), load average "
        f"{', '.join(f'{v:.1f}' for v in m['load_average'] or [])} at start; "
        f"JAX {m['jax']} ({m['jax_backend']}, {len(m['jax_devices'])} devices), float64. "
        "Per-rollout time is wall-clock time with every core in use (jaxsnake sharded over "
        "one XLA host device per core, MuJoCo on one thread per core; the NumPy baseline, "
        "as written, uses one); the speed targets are judged on it. CPU time (all threads "
        "of the process) is given too: on a shared machine it is the steadier figure.",
        "",
        markdown_table(HEADERS, summary_rows(results)),
        "",
    ]
    if "scaling" in results:
        lines += ["## Scaling", "", scaling_table(results)]
    if "profile" in results:
        lines += ["## Profile", "", profile_table(results["profile"]), ""]
    atomic_write_text(os.path.join(RESULTS, stem + ".md"), "\n".join(lines))
    plot(results, stem)


def plot(results: dict, stem: str) -> None:
    """`<stem>-scaling.png` (if the scaling section ran) and `<stem>-per-rollout.png`."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = results.get("scaling")
    if sc:
        fig, axes = plt.subplots(2, 2, figsize=(10, 8))
        ns = sorted({r["n_links"] for r in sc["rows"]})
        bs = sorted({r["batch"] for r in sc["rows"]})
        for row, (key, label) in enumerate(
            (
                ("cpu_us_per_rollout_per_sim_s", "CPU µs per rollout per simulated s"),
                ("cpu_us_per_rollout_step", "CPU µs per rollout per step"),
            )
        ):
            for b in bs:
                sel = sorted((r for r in sc["rows"] if r["batch"] == b), key=lambda r: r["n_links"])
                axes[row, 0].loglog(
                    [r["n_links"] for r in sel], [r[key] for r in sel], "o-", label=f"B = {b}"
                )
            for n in ns:  # the large robots, run at one B only, are drawn on the left only
                sel = sorted((r for r in sc["rows"] if r["n_links"] == n), key=lambda r: r["batch"])
                if len(sel) < 2:
                    continue
                axes[row, 1].loglog(
                    [r["batch"] for r in sel], [r[key] for r in sel], "o-", label=f"N = {n}"
                )
            axes[row, 0].set_xlabel("links N")
            axes[row, 1].set_xlabel("batch B")
            for ax, ticks in ((axes[row, 0], ns), (axes[row, 1], bs)):
                ax.set_xticks(ticks, [str(t) for t in ticks])
                ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            for ax in axes[row]:
                ax.set_ylabel(label)
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=8)
        fig.suptitle(
            f"jaxsnake.sweep cost per rollout (default engine, chunk and solver "
            f"{default_solver_name()}, rtol 1e-6)"
        )
        fig.tight_layout()
        atomic_savefig(fig, os.path.join(RESULTS, stem + "-scaling.png"), dpi=120)
        plt.close(fig)

    rows = [r for r in summary_rows(results) if r[2] is not None and "demo" not in r[0]]
    if rows:
        fig, ax = plt.subplots(figsize=(9, 0.5 * len(rows) + 1.5))
        labels = [r[0] for r in rows]
        ax.barh(range(len(rows)), [r[2] for r in rows])
        ax.set_yticks(range(len(rows)), labels, fontsize=8)
        ax.set_xscale("log")
        ax.invert_yaxis()
        ax.set_xlabel("CPU ms per rollout (log scale)")
        ax.set_title("Per-rollout cost, N = 10, t1 = 10 s")
        ax.grid(True, axis="x", which="both", alpha=0.3)
        fig.tight_layout()
        atomic_savefig(fig, os.path.join(RESULTS, stem + "-per-rollout.png"), dpi=120)
        plt.close(fig)


def print_summary(results: dict) -> None:
    """The main table (and the scaling table) on standard output."""
    m = results["machine"]
    log("")
    log(
        f"Machine: {m['platform']}; CPU {m['cpu_model']}, {m['cpu_count']} cores; "
        f"JAX {m['jax']} ({m['jax_backend']}); load average at start {m['load_average']}"
    )
    rows = summary_rows(results)
    widths = [62, 10, 10, 8, 9, 9, 20]
    head = HEADERS[:7]
    log("  ".join(h[:w].ljust(w) for h, w in zip(head, widths, strict=True)) + "  notes")
    for row in rows:
        cells = []
        for value, w in zip(row[:7], widths, strict=True):
            if isinstance(value, float):
                text = f"{value:.4g}"
            else:
                text = "–" if value is None else str(value)
            cells.append(text[:w].ljust(w))
        log("  ".join(cells) + "  " + str(row[7]))
    if "scaling" in results:
        log("")
        log(scaling_table(results))
