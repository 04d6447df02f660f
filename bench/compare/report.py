"""The results' summary (rows and ratios against JAX) and their Markdown table (RESULTS.md)."""

from __future__ import annotations

import numpy as np

from bench.compare.shared import N_PERIODS
from bench.machine_limit import FLOP_PER_CYCLE_F64, cpu_hz


def _grad_rel_err(g, ref) -> float:
    g, ref = np.asarray(g), np.asarray(ref)
    return float(np.max(np.abs(g - ref)) / np.max(np.abs(ref)))


def summarize(r: dict) -> dict:
    """The rows of the table (seconds) and the ratios against JAX."""
    w = r["workers"]
    js, jb, jg = w["jax_single"], w["jax_batch"], w["jax_grad"]
    ss, sb, sg = w["scipy_single"], w["scipy_batch"], w["scipy_grad"]
    cs, cb, cg = w["casadi_single"], w["casadi_batch"], w["casadi_grad"]
    g_ref = jg["reverse"]["value"]
    rows = [
        # (task, contender, median s, compile s, peak MiB, note)
        ("single", "JAX jit", js["time_s"], js["compile_s"], js["peak_rss_MiB"], ""),
        (
            "single",
            "SciPy LSODA + events",
            ss["time_s"],
            None,
            ss["peak_rss_MiB"],
            f"rtol {ss['tolerance']['rtol']:g}",
        ),
        (
            "single",
            "JAX jit, smoothed model",
            js["smoothed"]["time_s"],
            js["smoothed"]["compile_s"],
            None,
            "CasADi's model",
        ),
        (
            "single",
            "CasADi VM mapaccum",
            cs["vm"]["time_s"],
            cs["build_functions_s"],
            cs["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "single",
            "CasADi codegen mapaccum",
            cs["codegen"]["time_s"],
            cs["codegen"]["codegen_s"] + cs["codegen"]["gcc_s"],
            cs["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "batch",
            f"JAX vmap ({jb['devices']} devices)",
            jb["time_s"],
            jb["first_call_incl_compile_s"] - jb["time_s"],
            jb["peak_rss_MiB"],
            f"N {jb['N']}",
        ),
        (
            "batch",
            f"JAX vmap ({jb['devices']} devices), smoothed model",
            jb["smoothed"]["time_s"],
            jb["smoothed"]["first_call_incl_compile_s"] - jb["smoothed"]["time_s"],
            None,
            "CasADi's model",
        ),
        (
            "batch",
            "SciPy loop (scaled)",
            sb["time_s"],
            None,
            sb["peak_rss_MiB"],
            f"{sb['subset']} timed",
        ),
        (
            "batch",
            f"CasADi VM map ({cb['threads']} threads)",
            cb["vm"]["time_s"],
            cb["build_functions_s"],
            cb["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "batch",
            f"CasADi codegen map ({cb['threads']} threads)",
            cb["codegen"]["time_s"],
            cb["codegen"]["codegen_s"] + cb["codegen"]["gcc_s"],
            cb["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "loss",
            "JAX forward loss",
            jg["forward"]["time_s"],
            jg["forward"]["compile_s"],
            None,
            "",
        ),
        ("loss", "SciPy loss", sg["forward"]["time_s"], None, sg["peak_rss_MiB"], ""),
        (
            "loss",
            "CasADi loss, VM",
            cg["forward_vm"]["time_s"],
            cg["build_functions_s"],
            cg["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "loss",
            "CasADi loss, codegen",
            cg["forward_codegen"]["time_s"],
            cg["codegen"]["codegen_s"] + cg["codegen"]["gcc_s"],
            cg["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "gradient",
            "JAX reverse (grad)",
            jg["reverse"]["time_s"],
            jg["reverse"]["compile_s"],
            jg["peak_rss_MiB"],
            "",
        ),
        (
            "gradient",
            "JAX forward (jacfwd)",
            jg["forward_mode"]["time_s"],
            jg["forward_mode"]["compile_s"],
            jg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(jg['forward_mode']['value'], g_ref):.1e}",
        ),
        (
            "gradient",
            "SciPy central differences",
            sg["fd_central"]["time_s"],
            None,
            sg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(sg['fd_central']['value'], g_ref):.1e}",
        ),
        (
            "gradient",
            "CasADi AD, VM",
            cg["reverse_vm"]["time_s"],
            cg["build_functions_s"],
            cg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(cg['reverse_vm']['value'], g_ref):.1e} (smoothed)",
        ),
        (
            "gradient",
            "CasADi AD, codegen",
            cg["reverse_codegen"]["time_s"],
            cg["codegen"]["codegen_s"] + cg["codegen"]["gcc_s"],
            cg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(cg['reverse_codegen']['value'], g_ref):.1e} (smoothed)",
        ),
    ]
    jax_time = {
        "single": js["time_s"],
        "batch": jb["time_s"],
        "loss": jg["forward"]["time_s"],
        "gradient": jg["reverse"]["time_s"],
    }
    table = [
        {
            "task": t,
            "contender": c,
            "median_s": m,
            "ratio_vs_jax": m / jax_time[t],
            "compile_s": comp,
            "peak_rss_MiB": mem,
            "note": note,
        }
        for t, c, m, comp, mem, note in rows
    ]
    jax_per = jb["per_trajectory_s"]
    casadi_best = min(cb["vm"]["per_trajectory_s"], cb["codegen"]["per_trajectory_s"])
    casadi_best_single = min(cs["vm"]["time_s"], cs["codegen"]["time_s"])
    goals = {
        "batched_jax_vs_scipy_loop_per_trajectory": {
            "measured": sb["per_trajectory_s"] / jax_per,
            "goal": 500.0,
        },
        "batched_jax_vs_casadi_best_per_trajectory": {
            "measured": min(casadi_best, casadi_best_single) / jax_per,
            "goal": 10.0,
        },
        "reverse_gradient_over_forward_rollout": {
            "measured": jg["reverse"]["time_s"] / jg["forward"]["time_s"],
            "goal": 3.0,
            "lower_is_better": True,
        },
    }
    goals["same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory"] = {
        "measured": min(casadi_best, casadi_best_single) / jb["smoothed"]["per_trajectory_s"],
        "goal": 10.0,
        "note": "not the issue's goal: JAX on CasADi's smoothed model, to separate tool from model",
    }
    for g in goals.values():
        low = g.get("lower_is_better", False)
        g["met"] = g["measured"] <= g["goal"] if low else g["measured"] >= g["goal"]
    return {"table": table, "goals": goals}


def _fmt_s(x) -> str:
    if x is None:
        return "-"
    if x >= 1.0:
        return f"{x:.2f} s"
    if x >= 1e-3:
        return f"{x * 1e3:.2f} ms"
    return f"{x * 1e6:.0f} us"


def markdown(r: dict) -> str:
    m, s, w = r["machine"], r["summary"], r["workers"]
    v = m["versions"]
    lines = [
        "# JAX against SciPy and CasADi (issue 7)",
        "",
        f"`{r['command']}` on {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable by the"
        f" run), load average {m['load_average_start'][0]:.2f} at the start and"
        f" {m['load_average_end'][0]:.2f} at the end; XLA_FLAGS `{m['xla_flags'] or '(none)'}`."
        f" Python {v['python']}, jax {v['jax']}, jaxlib {v['jaxlib']}, numpy {v['numpy']},"
        f" scipy {v['scipy']}, casadi {v['casadi']}, {v['gcc']}. Total"
        f" {r['total_wall_s']:.0f} s.",
        "",
        "One 1 s closed-loop rollout of the paper's scenario (1000 controller periods); a batch of"
        f" N = {w['jax_batch']['N']} rollouts with Fs Fc Bv tau_v Cd uniform within +-20 %; the"
        " gradient of a trajectory loss with respect to Fs Fc Bv tau_v Cd. Medians of repeated"
        " runs after compilation; ratio = time / JAX's time for the same task (above 1: JAX is"
        " faster); compile: JAX's first call (tracing and XLA), CasADi VM building its"
        " functions, CasADi codegen generating C and gcc -O2; peak RSS of the contender's own"
        " process (JAX's includes its compilations; '-': in the process of the task's other"
        " JAX row).",
        "",
        "| task | contender | median | ratio vs JAX | compile | peak RSS | note |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in s["table"]:
        mem = "-" if row["peak_rss_MiB"] is None else f"{row['peak_rss_MiB']:.0f} MiB"
        lines.append(
            f"| {row['task']} | {row['contender']} | {_fmt_s(row['median_s'])} |"
            f" {row['ratio_vs_jax']:.2f} | {_fmt_s(row['compile_s'])} | {mem} | {row['note']} |"
        )
    a = r["accuracy"]
    lines += [
        "",
        f"Accuracy of the single rollout against the fine reference (SciPy Radau, rtol 1e-10,"
        f" exact events; final z = {r['setup']['fine_final_z_mm']:.6f} mm):",
        "",
        "| contender | final z - reference | max abs z error | max abs p1 error |",
        "| --- | --- | --- | --- |",
    ]
    for name, label in (("jax", "JAX"), ("scipy", "SciPy"), ("casadi", "CasADi (smoothed)")):
        lines.append(
            f"| {label} | {a[name]['final_dz_mm']:.2e} mm | {a[name]['max_abs_dz_mm']:.2e} mm |"
            f" {a[name]['max_abs_dp1_kPa']:.2f} kPa |"
        )
    ba = r["batch_agreement"]
    lines += [
        "",
        f"Batch final positions against JAX's: SciPy subset within"
        f" {ba['scipy_vs_jax_max_dz_final_mm']:.1e} mm, CasADi (smoothed) within"
        f" {ba['casadi_vs_jax_max_dz_final_mm']:.1e} mm; CasADi against JAX on the same smoothed"
        f" model within {ba['casadi_vs_jax_smoothed_max_dz_final_mm']:.1e} mm.",
        "",
        "| goal (issue 7) | measured | goal | met |",
        "| --- | --- | --- | --- |",
    ]
    labels = {
        "batched_jax_vs_scipy_loop_per_trajectory": "batched JAX vs SciPy loop, per trajectory",
        "batched_jax_vs_casadi_best_per_trajectory": "batched JAX vs CasADi's best, per trajectory",
        "reverse_gradient_over_forward_rollout": "reverse gradient / forward rollout",
        "same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory": "(same model)"
        " batched JAX on the smoothed model vs CasADi's best",
    }
    for k, g in s["goals"].items():
        sign = "<=" if g.get("lower_is_better") else ">="
        lines.append(
            f"| {labels[k]} | {g['measured']:.1f}x | {sign} {g['goal']:g}x |"
            f" {'yes' if g['met'] else 'no'} |"
        )
    prof = w["jax_single"]["profile"]
    body = max(prof["while_bodies"], key=lambda b: b["kernels"], default=None)
    if body is not None:
        per_period_us = w["jax_single"]["time_s"] / N_PERIODS * 1e6
        lines += [
            "",
            f"Profile of the JAX rollout: the scan body (one controller period) compiles to"
            f" {body['kernels']} XLA:CPU kernels ({body['fusions']} fusions,"
            f" {body['custom_calls']} custom calls); XLA's cost analysis of one period"
            f" {prof['one_period']['flops']:.0f} flops and"
            f" {prof['one_period']['transcendentals']:.0f} transcendentals;"
            f" {per_period_us:.1f} us per period, i.e."
            f" {per_period_us * 1e3 / max(body['kernels'], 1):.0f} ns per kernel. CasADi's period"
            f" is {w['casadi_single']['period_sx_ops']} SX nodes, run as one straight-line"
            " function.",
        ]
    rprof = w["jax_grad"]["reverse"].get("profile", {})
    rk = [b["kernels"] for b in rprof.get("while_bodies", [])]
    if body is not None and rk:
        g = s["goals"]["reverse_gradient_over_forward_rollout"]["measured"]
        lines += [
            "",
            f"Profile of the JAX reverse gradient: its loops compile to {' + '.join(map(str, rk))}"
            f" kernels per period (the per-period Jacobians on the way forward, their transposes"
            f" on the way back) against {body['kernels']} for the rollout:"
            f" {sum(rk) / body['kernels']:.1f}x the kernels, {g:.1f}x the time.",
        ]
    if body is not None:
        jb, cs = w["jax_batch"], w["casadi_single"]
        flops = prof["one_period"]["flops"]
        gflops = flops * N_PERIODS * jb["N"] / jb["time_s"] / 1e9
        peak = m["cores_usable"] * cpu_hz() * FLOP_PER_CYCLE_F64 / 1e9
        sm_ratio = s["goals"]["same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory"]
        lines += [
            "",
            "Why the goals are missed, and what would close them:",
            "",
            f"- Batched JAX runs {flops * N_PERIODS * jb['N'] / 1e9:.1f} Gflop in"
            f" {jb['time_s']:.2f} s ({gflops:.1f} GFLOP/s, {gflops / peak * 100:.0f} % of the"
            f" float64 peak of the {m['cores_usable']} usable core(s) at"
            f" {cpu_hz() / 1e9:.1f} GHz x {FLOP_PER_CYCLE_F64} flop/cycle)."
            f" Its {jb['N']}-wide kernels are not"
            f" dispatch-bound ({body['kernels']} kernels per period against"
            f" {jb['time_s'] / N_PERIODS * 1e3:.2f} ms per batch period); this bench does not"
            " split the rest (float64 exp and log, memory traffic between the kernels;"
            " `bench/montecarlo_bench.py` times them). 500x over SciPy's loop would need the"
            " batch several times closer to the peak, or fewer operations per period.",
            f"- CasADi's best runs a cheaper and less accurate model (a fixed-step smoothed"
            f" plant: {cs['period_sx_ops']} SX nodes per period against {flops:.0f} flops"
            f" and {prof['one_period']['transcendentals']:.0f} transcendentals for the exact"
            " events and the exponential integrator) as straight-line scalar C. On the same"
            f" smoothed model batched JAX is {sm_ratio['measured']:.1f}x CasADi's best, so the"
            " model accounts for part of the gap and XLA:CPU's low vector efficiency (above)"
            " for the rest; closing it means the batch nearer the peak (or float32, a GPU).",
            "- The single rollout is dispatch-bound, and the gradient largely: XLA:CPU runs"
            " each kernel of the scan body as a separate call (the kernel counts above). Tried"
            " by hand once, not part of this run: `lax.scan(..., unroll=4)` gave 4x the kernels"
            " per loop body and no speed-up, and jaxlib 0.10.2 ignores"
            " `--xla_cpu_use_thunk_runtime=false`. A period compiled as one function, as"
            " CasADi's code generation does, is what would close it.",
        ]
    return "\n".join(lines) + "\n"
