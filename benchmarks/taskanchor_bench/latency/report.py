"""The markdown page of one `taskanchor-bench latency` run (benchmarks/results/latency.md)."""

from __future__ import annotations

from typing import Any

from taskanchor_bench.latency import flops, history_sweep

STATS = ("p50_ms", "p95_ms", "p99_ms")


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _stats(stats: dict[str, float] | None) -> str:
    """p50 / p95 / p99 in one cell."""
    return "-" if stats is None else " / ".join(f"{stats[key]:.2f}" for key in STATS)


def _ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}x"


def _others(cpu: dict[str, float | None]) -> str:
    """How much of the machine other processes took while this run ran."""
    if cpu["others_cpu_s"] is None:
        return "other processes' CPU use unknown (no /proc/stat)"
    return (
        f"other processes used {max(0.0, cpu['others_cpu_s']):.0f} CPU-s during the run's "
        f"{cpu['wall_s']:.0f} s ({100 * cpu['others_share_of_machine']:.0f} % of the machine; "
        f"this run and its servers: {cpu['own_cpu_s']:.0f} CPU-s)"
    )


def header(results: dict[str, Any]) -> list[str]:
    m, git, config = results["machine"], results["git"], results["config"]
    commit = git["commit"] or "unknown"
    dirty = " (with uncommitted changes)" if git["dirty"] else ""
    gpu = f", GPU {m['gpu']}" if "gpu" in m else ""
    mode = "quick (CI) settings: tiny repeats, short histories" if config["quick"] else "full run"
    return [
        "# Latency: adapter overhead, history growth, transports, concurrency, efficiency",
        "",
        f"Command: `{results['command']}`",
        "",
        f"- Machine: {m['cpu_model']}, {m['cores']} cores ({m['cores_available']} available), "
        f"torch {m['torch']} with **{m['torch_threads']} threads**, device `{m['device']}`{gpu}",
        f"- Date: {results['date']}; commit `{commit}`{dirty}",
        f"- Load average (1 min): {m['load_average_1m_at_start']:.2f} at start, "
        f"{m['load_average_1m_at_end']:.2f} at end; {_others(m['cpu_during_run'])}",
        f"- Settings: {mode}; fp32; one session (B = 1) unless said otherwise; latencies are per "
        "call after a burn-in phase, as p50 / p95 / p99 in ms",
        "",
    ]


def targets_table(results: dict[str, Any]) -> list[str]:
    lines = [
        "## Targets (the project's goals, from this one run)",
        "",
        "| # | goal | what is measured | measured | threshold | result |",
        "|---|---|---|---|---|---|",
    ]
    for t in results["targets"]:
        sign = "<=" if t["at_most"] else ">="
        measured = _ratio(t["measured"]) if t["measured"] is not None else t["note"]
        lines.append(
            f"| {t['number']} | {t['goal']} | {t['ratio']} | {measured} "
            f"| {sign} {t['threshold']:g} | **{t['verdict']}** |"
        )
    return [*lines, ""]


def overhead_section(results: dict[str, Any]) -> list[str]:
    section = results["adapter_overhead"]
    lines = [
        "## 1. Adapter overhead per call",
        "",
        "Base alone, adapter step alone, and base + adapter, timed in turn (burn-in excluded). "
        "The adapter reads a serving-path memory (running sums) of "
        f"{results['config']['overhead_frames']} past frames and adds the new frame's terms.",
        "",
        "| shapes | tokens x d_b | base | adapter alone | base + adapter | overhead (p50) "
        "| adapter GFLOP | base GFLOP |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in section.items():
        base_gflop = f"{row['base_gflop']:.2f}" if "base_gflop" in row else "-"
        lines.append(
            f"| {name} | {row['tokens']} x {row['d_b']} | {_stats(row['base'])} "
            f"| {_stats(row['adapter'])} | {_stats(row['base_with_adapter'])} "
            f"| {row['overhead_p50_ms']:+.2f} ms ({row['overhead_p50_pct']:+.1f} %) "
            f"| {row['adapter_gflop']:.2f} | {base_gflop} |"
        )
    paper = next((row for row in section.values() if "base_description" in row), None)
    if paper is not None:
        lines += [
            "",
            f"**The base at the paper shapes is a stand-in**: {paper['base_description']}. It "
            "is a tiny fraction of a real pi0.5 / X-VLA (the paper's pi0.5 chunk takes 62 ms on "
            "its GPU), so the % against it is not the paper's +3.4 %; the adapter's absolute "
            "time (its own column) is the number to compare.",
        ]
    default = section.get("default")
    if default is not None:
        stages = ", ".join(f"{k} {v:.2f} ms" for k, v in default["stage_p50_ms"].items())
        trained = "trained" if default["trained"] else "randomly initialised: no trained one yet"
        lines += [
            "",
            f"**default** = the shipped default policy ({trained}); `act_batch` with its adapter "
            "vs the same backbone as a REACTIVE policy; the base includes the visual encoder. "
            f"The policy's own split of the base + adapter call (p50): {stages}.",
        ]
    return [*lines, ""]


def sweep_section(results: dict[str, Any]) -> list[str]:
    lines = [
        "## 2. History sweep: serving path vs reference path",
        "",
        "One adapter step with F past frames in memory. Serving = running sums (constant size, "
        "the new frame's terms added once); reference = the paper's recompute from the whole "
        "memory bank. Both hold the same frames; `max diff` is the largest |serving - reference|"
        " over X~ and p of one step (fp32).",
        "",
    ]
    for name, rows in history_sweep.by_preset(results).items():
        lines += [
            f"**{name}**",
            "",
            "| past frames | serving | reference | reference / serving | reference GFLOP "
            "| memory bytes (serving / reference) | max diff |",
            "|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['frames']} | {_stats(r['serving'])} | {_stats(r['reference'])} "
            f"| {_ratio(r['reference_over_serving'])} | {r['reference_gflop']:.1f} "
            f"| {r['serving_memory_bytes']:,} / {r['reference_memory_bytes']:,} "
            f"| {r['max_abs_difference']:.1e} |"
            for r in rows
        ]
        lines.append("")
    return [*lines, "![adapter latency vs history length](history.png)", ""]


def transports_section(results: dict[str, Any]) -> list[str]:
    observation, in_process = results["observation"], results["in_process"]
    stub_in_process = results["stub_in_process"]
    cameras = ", ".join(observation["cameras"])
    lines = [
        "## 3. Transports: the server's overhead over its stack's floor",
        "",
        f"The same observation ({cameras}, state {observation['state_dim']} float32) through "
        f"the service in-process (`PolicyService.act` in a child process of its own, timed inside "
        f"it) and through `{results['server_command']}` (a child process, "
        "loopback), each transport beside an echo server of the same stack (FastAPI/uvicorn, "
        "grpc.aio, uvicorn WebSocket) that answers with the real server's reply bytes. Same "
        "client code for both. Server overhead = round trip - in-process call; floor = echo "
        "round trip (p50s). The stub columns repeat this against the same server with the "
        "model taken out (`stub_server`: zeros at once) and its own in-process service, so "
        "their overhead is the server's code alone.",
        "",
        f"- In-process call (`PolicyService.act`, batcher included): {_stats(in_process)}; "
        f"the service's own `timing_ms` at p50: total {_ms(in_process['service_total_p50_ms'])}"
        f" ms, model {_ms(in_process['service_infer_p50_ms'])} ms",
        f"- Stub in-process call: {_stats(stub_in_process)}",
        "",
        "| transport | request / reply bytes | round trip | echo floor | server overhead "
        "| overhead / floor | server `timing_ms` total / model (p50) | stub round trip "
        "| stub overhead / floor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in results["transports"].items():
        lines.append(
            f"| {name} | {row['request_bytes']:,} / {row['reply_bytes']:,} "
            f"| {_stats(row['round_trip'])} | {_stats(row['echo'])} "
            f"| {row['overhead_ms']:.2f} ms | **{_ratio(row['overhead_over_floor'])}** "
            f"| {_ms(row['server_total_p50_ms'])} / {_ms(row['server_infer_p50_ms'])} ms "
            f"| {_stats(row['stub'])} | {_ratio(row['stub_overhead_over_floor'])} |"
        )
    return [*lines, *_baseline_warning(results), "", "![latency by transport](transports.png)", ""]


def _baseline_warning(results: dict[str, Any]) -> list[str]:
    """A negative overhead means the in-process baseline ran slower than the server itself."""
    if all(row["overhead_ms"] >= 0 for row in results["transports"].values()):
        return []
    in_process = results["in_process"]["service_infer_p50_ms"]
    served = [row["server_infer_p50_ms"] for row in results["transports"].values()]
    negative = [name for name, row in results["transports"].items() if row["overhead_ms"] < 0]
    return [
        "",
        f"**The real-model overhead is below the model's own spread in this run**: the model "
        f"took {_ms(in_process)} ms per call in the in-process service and "
        f"{_ms(min(v for v in served if v is not None))} ms in the server process (same "
        f"checkpoint, threads and batching), so round trip - in-process call came out negative "
        f"for {', '.join(negative)}. The goals of section 3 read the stub columns, whose "
        "calls run no model.",
    ]


def concurrency_section(results: dict[str, Any]) -> list[str]:
    section = results["concurrency"]
    commands = section["server_commands"]
    ceilings = {row["batch"]: row for row in section["model_scaling"]}
    lines = [
        "## 4. Concurrency: batching on vs off, and against the model's own ceiling",
        "",
        "N sessions, each a client process of its own on the thin client, acting back to back "
        f"on the same observation. Batching on: `{commands['batched']}`; off (HTTP msgpack "
        f"only): `{commands['unbatched']}`. Throughput = calls completed per second of the "
        "recorded window (the configured seconds, or longer, until every session has "
        "completed a call in it); mean batch = the server's batch-size histogram over the window; "
        "CPU = seconds of CPU per second of the window (2.0 = both cores of a 2-core machine), "
        "of the server process and of all client processes together. Of ceiling = throughput "
        "/ the default policy's `act_batch` for that many sessions at once in this process (no "
        "transport, no waiting), measured right before and right after the level's batched "
        "runs (the mean of the two). Where the rest goes: model busy = the share of the window "
        "the server's model spent in forwards (`taskanchor_model_busy_seconds`), and a "
        "forward's mean length in the server beside the same batch's p50 alone; of ceiling "
        "is about busy x (alone / in server).",
        "",
        "| sessions | transport | calls/s | latency | mean batch | model busy | forward ms "
        "(server / alone) | server CPU | client CPU (ms per call) | of ceiling |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for transport, label in TRANSPORT_LABELS.items():
        for row in section["batched"][transport]:
            alone = ceilings[row["sessions"]]["forward"]["p50_ms"]
            lines.append(_level_row(row, label, alone, f"{row['of_ceiling']:.2f}"))
    for row in section["unbatched"]:
        alone = ceilings[1]["forward"]["p50_ms"] if 1 in ceilings else None
        lines.append(_level_row(row, "HTTP msgpack, batching off", alone, "-"))
    lines += [
        "",
        "The ceiling, p50 / p95 / p99 of one forward (before the level's runs; sessions per "
        "second: the mean of before and after):",
        "",
        "| batch | forward | sessions per second (before / after) |",
        "|---|---|---|",
    ]
    for batch, row in ceilings.items():
        before, after = row["before_after"]
        lines.append(
            f"| {batch} | {_stats(row['forward'])} | {row['throughput_per_s']:.1f} "
            f"({before['throughput_per_s']:.1f} / {after['throughput_per_s']:.1f}) |"
        )
    first, most = min(ceilings), section["most_sessions"]
    lines += [
        "",
        f"So batching {most} calls into one forward can at best raise throughput "
        f"{_ratio(section['model_ceiling'])} over batch {first} with this model on this "
        f"machine; batched over unbatched at {most} sessions (HTTP msgpack): "
        f"{_ratio(section['batched_over_unbatched'])}.",
    ]
    return [*lines, ""]


TRANSPORT_LABELS = {"http_msgpack": "HTTP msgpack", "grpc": "gRPC"}


def _level_row(row: dict[str, Any], label: str, alone_ms: float | None, of_ceiling: str) -> str:
    batch = _maybe(row["mean_batch_size"])
    forward = f"{_maybe(row['server_forward_ms'])} / {_maybe(alone_ms)}"
    client = f"{row['client_cpu_share']:.2f} ({_maybe(row['client_cpu_ms_per_call'])})"
    return (
        f"| {row['sessions']} | {label} | {row['throughput_per_s']:.1f} | "
        f"{_stats(row['latency'])} | {batch} | {row['model_busy_share']:.2f} | {forward} | "
        f"{row['server_cpu_share']:.2f} | {client} | {of_ceiling} |"
    )


def _maybe(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def efficiency_section(results: dict[str, Any]) -> list[str]:
    section = results["compute_efficiency"]
    gemm = section["gemm"]
    lines = [
        "## 5. Compute efficiency",
        "",
        f"Machine: fp32 `torch.mm` of two {gemm['n']} x {gemm['n']} matrices, "
        f"**{gemm['gflops_per_s']:.0f} GFLOP/s** at p50 ({results['machine']['torch_threads']} "
        "threads). Adapter FLOPs per call from the configuration:",
        "",
        "```",
        flops.FORMULA,
        "```",
        "",
        "| shapes | GFLOP (formula / FlopCounterMode) | MLP share | adapter p50 | adapter GFLOP/s "
        "| of GEMM | MLP GEMMs alone, up / down (GFLOP/s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in section["presets"].items():
        mlp = row["mlp_gemms"]
        lines.append(
            f"| {name} | {row['flops_formula'] / 1e9:.3f} / {row['flops_counted'] / 1e9:.3f} "
            f"| {100 * row['mlp_share_of_flops']:.0f} % | {row['adapter_p50_ms']:.2f} ms "
            f"| {row['adapter_gflops_per_s']:.0f} | **{100 * row['fraction_of_gemm']:.0f} %** "
            f"| {mlp['up_gflops_per_s']:.0f} / {mlp['down_gflops_per_s']:.0f} |"
        )
    for name, row in section["presets"].items():
        lines += [
            "",
            f"Where the {name} adapter step's time goes (torch.profiler, self time per operator):",
            "",
            "| operator | ms per step | share | calls per step |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| `{op['operator']}` | {op['ms_per_step']:.2f} | {100 * op['share']:.0f} % "
            f"| {op['calls_per_step']:g} |"
            for op in row["operator_profile"]
        ]
    return [*lines, ""]


def to_markdown(results: dict[str, Any]) -> str:
    lines = [
        *header(results),
        *targets_table(results),
        *overhead_section(results),
        *sweep_section(results),
        *transports_section(results),
        *concurrency_section(results),
        *efficiency_section(results),
    ]
    return "\n".join(lines)
