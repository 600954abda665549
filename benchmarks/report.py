"""The benchmark's results as ``latency.md`` (tables, targets), ``latency.json`` (everything) and
``latency.png`` (latency and throughput against concurrency and K)."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

from benchmarks import loadgen, model_latency

INTERFACES = {
    "http-v1": "HTTP /v1/forecast",
    "http-v1-binary": "HTTP /v1/forecast, binary answer",
    "http-kserve-json": "HTTP KServe infer, JSON",
    "http-kserve-binary": "HTTP KServe infer, binary",
    "grpc": "gRPC Forecast",
}


# --- readings --------------------------------------------------------------------------------------


def parse_wrk(text: str) -> dict:
    """p50/p90/p99 (ms) and requests per second from ``wrk --latency`` output."""
    units = {"us": 1e-3, "ms": 1.0, "s": 1e3}
    out: dict = {}
    for percent, key in (("50", "p50_ms"), ("90", "p90_ms"), ("99", "p99_ms")):
        match = re.search(rf"^\s+{percent}%\s+([\d.]+)(us|ms|s)\s*$", text, re.MULTILINE)
        if match:
            out[key] = float(match.group(1)) * units[match.group(2)]
    match = re.search(r"Requests/sec:\s+([\d.]+)", text)
    if match:
        out["throughput_rps"] = float(match.group(1))
    match = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", text)
    out["errors"] = int(match.group(1)) if match else 0
    return out


def mean_batch(metrics_text: str) -> float | None:
    """Requests per ONNX Runtime call, from the ``interact_batch_size`` histogram."""
    total = count = 0.0
    for line in metrics_text.splitlines():
        if line.startswith("interact_batch_size_sum"):
            total += float(line.rsplit(" ", 1)[1])
        elif line.startswith("interact_batch_size_count"):
            count += float(line.rsplit(" ", 1)[1])
    return total / count if count else None


# --- helpers -----------------------------------------------------------------------------------------


def _find(rows, **match):
    for row in rows or ():
        if all(row.get(k) == v for k, v in match.items()):
            return row
    return None


def _ms(value) -> str:
    return "-" if value is None else f"{value:.3f}" if value < 10 else f"{value:.1f}"


def _x(value) -> str:
    return "-" if value is None else f"{value:.2f}x" if value < 10 else f"{value:.0f}x"


def _ratio(a, b):
    return None if a is None or b in (None, 0) else a / b


def _rps(value) -> str:
    return "-" if value is None else f"{value:.0f}"


def _processes_rows(results: dict) -> list[dict]:
    return (results.get("processes") or {}).get("rows", [])


def _setup(row: dict) -> str:
    """What served a row and how the clients reached it."""
    what = INTERFACES[row["target"]] if row.get("target") else f"{row['streams']} streams"
    extra = []
    if row.get("processes", 1) > 1:
        extra.append(f"{row['processes']} processes")
    if row.get("channels", 1) > 1:
        extra.append(f"{row['channels']} channels")
    if row.get("burst", 1) > 1:
        extra.append(f"{row['burst']} observations per message")
    return what + (f", {', '.join(extra)}" if extra else "")


def _per_message(row: dict) -> str:
    return f", {row['burst']} observations per message" if row.get("burst", 1) > 1 else ""


def _stream_label(row: dict) -> str:
    """A streams table's first cell: how many, aligned or not, observations per message."""
    label = f"{row['streams']}{' aligned' if row.get('aligned') else ''}"
    return label + (f", {row['burst']} per message" if row.get("burst", 1) > 1 else "")


def ort_alone_rps(results: dict) -> float:
    return max(r["throughput_rps"] for r in results["raw_throughput"])


def k_ratio(results: dict, target: str) -> tuple[float, str] | None:
    """K=64 over K=1 at c=1 (p50) for one target, and how the report writes it; None if not measured.
    Measured in alternating blocks (``k_scaling``) where the run has it, else from the K rows."""
    paired = (results.get("k_scaling") or {}).get(target)
    if paired:
        k1, k64 = paired["k1_p50_ms"], paired["k64_p50_ms"]
    else:
        rows = [_find(results["service"], target=target, k=k, concurrency=1) for k in (1, 64)]
        if not all(rows):
            return None
        k1, k64 = (row["p50_ms"] for row in rows)
    return k64 / k1, f"{k64 / k1:.2f} ({k64:.3f} / {k1:.3f} ms)"


def targets(results: dict) -> list[dict]:
    """Each target: what was measured, the goal, whether it is met."""
    service, raw = results["service"], results["raw"]
    raw8 = raw["8"]["p50_ms"]
    out = []

    def add(name, measured, goal, met, detail=""):
        out.append({"target": name, "measured": measured, "goal": goal, "met": bool(met), "detail": detail})

    http1 = _find(service, target="http-v1", k=8, concurrency=1)
    grpc1 = _find(service, target="grpc", k=8, concurrency=1)
    if http1:
        over = http1["p50_ms"] - raw8
        add("HTTP /v1/forecast, K=8, c=1: p50 over the raw ORT call", f"{over:.3f} ms "
            f"({http1['p50_ms']:.3f} vs {raw8:.3f})", "<= 1.0 ms", over <= 1.0)
        spread = http1["p99_ms"] / http1["p50_ms"]
        add("HTTP /v1/forecast, K=8, c=1: p99 / p50", f"{spread:.2f} ({http1['p99_ms']:.3f} ms)", "< 2", spread < 2)
    if grpc1:
        over = grpc1["p50_ms"] - raw8
        floor = _find(results.get("floor") or [], target="grpc", concurrency=1)
        add("gRPC Forecast, K=8, c=1: p50 over the raw ORT call", f"{over:.3f} ms "
            f"({grpc1['p50_ms']:.3f} vs {raw8:.3f})", "<= 0.5 ms", over <= 0.5,
            f"grpc.aio alone, answering prebuilt bytes: p50 {floor['p50_ms']:.3f} ms" if floor else "")
    http_k = [k_ratio(results, target) for target in ("http-v1", "http-v1-binary")]
    paired = results.get("k_scaling")
    how = (f"K=1 and K=64 in alternating blocks of {next(iter(paired.values()))['block']} calls, so both see the "
           "same moments (`benchmarks/k_scaling.py`); the table of K below measures one K after another") if paired else ""
    if http_k[0]:
        json_answer, binary_answer = http_k
        measured = f"JSON {json_answer[1]}" + (f"; binary answer {binary_answer[1]}" if binary_answer else "")
        met = (binary_answer or json_answer)[0] < 2
        add("HTTP /v1/forecast: K=64 / K=1 end to end (p50, c=1)", measured,
            "< 2 (with the binary opt-in)" if binary_answer else "< 2", met, how)
    grpc_k = k_ratio(results, "grpc")
    if grpc_k:
        add(f"{INTERFACES['grpc']}: K=64 / K=1 end to end (p50, c=1)", grpc_k[1], "< 2", grpc_k[0] < 2, how)
    alone = ort_alone_rps(results)
    # Runs of the processes section that the service level has not: several processes, or the one
    # process reached over a connection per client (its other rows are the service-level runs).
    several = [r for r in _processes_rows(results) if r["processes"] > 1 or r.get("channels", 1) > 1]
    c16 = [r for r in service if r["k"] == 8 and r["concurrency"] == 16]
    c16 += [r for r in several if r.get("target") and r["concurrency"] == 16]
    if c16:
        best = max(c16, key=lambda r: r["throughput_rps"])
        share = best["throughput_rps"] / alone
        add("Throughput at c=16 / ONNX Runtime alone (best interface)",
            f"{share:.0%} ({_setup(best)}: {best['throughput_rps']:.0f}/s vs {alone:.0f}/s)",
            ">= 70%", share >= 0.7,
            "; ".join(f"{_setup(r)} {r['throughput_rps'] / alone:.0%}" for r in c16))
    streams = [s for s in results.get("streams", []) if s["streams"] == 32 and not s.get("aligned")]
    streams += [s for s in several if s.get("streams") == 32]
    if streams:
        def stream_ok(s):
            return s.get("p99_ms", 1e9) < 10 and s["skipped"] == 0 and s["forecasts"] > 0

        s = min(streams, key=lambda s: (not stream_ok(s), s.get("p99_ms", 1e9)))
        others = [f"{_setup(o)}: p99 {o.get('p99_ms', float('nan')):.1f} ms" for o in streams if o is not s]
        for floor in (r for r in results.get("floor_streams") or [] if r["streams"] == 32):
            others.append(f"grpc.aio alone, answering prebuilt bytes{_per_message(floor)}: "
                          f"p99 {floor.get('p99_ms', float('nan')):.1f} ms")
        add("32 streams, 120 Hz in / 15 Hz out: p99 and forecasts skipped",
            f"p99 {s.get('p99_ms', float('nan')):.2f} ms, skipped {s['skipped']} of {s['forecasts'] + s['skipped']} "
            f"({_setup(s)})", "< 10 ms, 0 skipped", stream_ok(s), "; ".join(others))
    out += client_targets(results)
    peer = results.get("peer")
    if peer:
        ours = max((r for r in service if r["k"] == 8 and r["target"] == "http-v1"), key=lambda r: r["throughput_rps"])
        theirs = max((r for r in peer if r["k"] == 8), key=lambda r: r["throughput_rps"])
        ratio = ours["throughput_rps"] / theirs["throughput_rps"]
        add("Throughput vs the peer at K=8 (best of each, HTTP /v1/forecast)",
            f"{ratio:.0f}x ({ours['throughput_rps']:.0f}/s at c={ours['concurrency']} vs "
            f"{theirs['throughput_rps']:.0f}/s at c={theirs['concurrency']})", ">= 5x", ratio >= 5)
    return out


# --- markdown ------------------------------------------------------------------------------------------


def markdown(results: dict, png_name: str) -> str:
    raw = results["raw"]
    alone = ort_alone_rps(results)
    peer = results.get("peer") or []
    lines = [
        "# Latency and throughput: model, service, streams, against ONNX Runtime alone and a peer",
        "",
        f"Command: `make bench` (`{results['command']}`), {results['wall_s']} s.  ",
        f"Machine: {results['machine']['cpus']} cores ({results['machine']['processor']}), "
        f"{results['machine']['platform']}, Python {results['machine']['python']}, onnxruntime "
        f"{results['versions']['onnxruntime']}, torch {results['versions']['torch']}.  ",
        f"Load average (1, 5, 15 min) at the start {results['load_average_start']}, at the end "
        f"{results['load_average_end']} (other work shares these 2 cores: compare within this run).  ",
        f"Model: `{results['model']}` ({results['model_card_description']}). Started {results['started']}.",
        "",
        "Latencies in milliseconds, from the client (request's first byte written to the answer's last byte "
        "read), closed loop: each of the *c* clients sends its next request when the last is answered. "
        "*x raw*: the figure divided by the raw ONNX Runtime call on the same input (`session.run`, "
        "same scene, same K, back to back, the server's thread settings). *ORT alone*: the most calls "
        f"per second ONNX Runtime itself makes on these cores ({alone:.0f}/s: the best of one and two "
        "threads calling one session). Load generators run in their own process: HTTP on raw keep-alive "
        "sockets (asyncio + uvloop, prebuilt request bytes; about 15 us per call, where httpx costs "
        "~1 ms), gRPC on `grpc.aio` (the blocking stub at c=1).",
        "",
        f"![latency and throughput]({png_name})",
        "",
        "## Targets",
        "",
        "| target | measured | goal | met |",
        "|---|---|---|---|",
    ]
    for t in targets(results):
        detail = f" ({t['detail']})" if t["detail"] else ""
        lines.append(f"| {t['target']} | {t['measured']}{detail} | {t['goal']} | {'yes' if t['met'] else '**no**'} |")

    lines += [
        "",
        "## Service level, K = 8",
        "",
        "| interface | c | p50 | p90 | p99 | per s | p50 x raw | p99 x raw p99 | per s / ORT alone | "
        "per s x peer | server CPU per request (us) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    raw8 = raw["8"]
    for target in INTERFACES:
        for r in [r for r in results["service"] if r["target"] == target and r["k"] == 8]:
            p = _find(peer, k=8, concurrency=r["concurrency"])
            lines.append(
                f"| {INTERFACES[target]} | {r['concurrency']} | {_ms(r.get('p50_ms'))} | {_ms(r.get('p90_ms'))} | "
                f"{_ms(r.get('p99_ms'))} | {_rps(r['throughput_rps'])} | {_x(_ratio(r.get('p50_ms'), raw8['p50_ms']))} | "
                f"{_x(_ratio(r.get('p99_ms'), raw8['p99_ms']))} | {r['throughput_rps'] / alone:.0%} | "
                f"{_x(_ratio(r['throughput_rps'], p and p['throughput_rps']))} | "
                f"{_rps(r.get('server_cpu_us_per_request'))} |"
                + (f" errors {r['errors']}" if r["errors"] else "")
            )
    for r in [r for r in peer if r["k"] == 8]:
        lines.append(
            f"| peer (FastAPI + torch eager, a pass per candidate) | {r['concurrency']} | {_ms(r.get('p50_ms'))} | "
            f"{_ms(r.get('p90_ms'))} | {_ms(r.get('p99_ms'))} | {_rps(r['throughput_rps'])} | "
            f"{_x(_ratio(r.get('p50_ms'), raw8['p50_ms']))} | {_x(_ratio(r.get('p99_ms'), raw8['p99_ms']))} | "
            f"{r['throughput_rps'] / alone:.0%} | 1x | {_rps(r.get('server_cpu_us_per_request'))} |"
        )

    lines += [
        "",
        "## End to end against K (c = 1, p50)",
        "",
        "*HTTP /v1/forecast, binary answer*: the same request with `Accept: application/octet-stream` "
        "(the forecasts as raw float32 bytes after a JSON header instead of JSON text).",
        "",
        "| K | raw ORT | HTTP /v1/forecast | x raw | vs K=1 | HTTP /v1/forecast, binary answer | x raw | vs K=1 | "
        "gRPC Forecast | x raw | vs K=1 | peer | peer / HTTP |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def p50(rows, target, k):
        row = _find(rows, target=target, k=k, concurrency=1)
        return row and row.get("p50_ms")

    for k in sorted(int(k) for k in raw):
        rk = raw[str(k)]["p50_ms"]
        cells = [_ms(rk)]
        for target in ("http-v1", "http-v1-binary", "grpc"):
            at_k, at_1 = p50(results["service"], target, k), p50(results["service"], target, 1)
            cells += [_ms(at_k), _x(_ratio(at_k, rk)), _x(_ratio(at_k, at_1))]
        peer_k = p50(peer, "http-v1", k)
        cells += [_ms(peer_k), _x(_ratio(peer_k, p50(results["service"], "http-v1", k)))]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")

    paced = results["raw_paced"]
    lines += [
        "",
        "## Streams: StreamForecast at 120 Hz in, 15 Hz out (K = 8)",
        "",
        "Latency from an observation written to the forecast for it read. Streams are spread over one "
        "output period (independent sensors); *aligned*: every stream in the same phase, so all their "
        "forecasts fall due at once (the worst case); *8 per message*: each stream sends the 8 observations "
        "of an output period in one `ObservationBurst`, written at the newest one's time (latency from that "
        "write). A model called at 15 Hz runs from cold caches: "
        f"the raw ORT call at that pace takes p50 {paced['p50_ms']:.3f} / p99 {paced['p99_ms']:.3f} ms "
        f"(back to back: {raw8['p50_ms']:.3f} / {raw8['p99_ms']:.3f} ms); *x raw* uses the paced figure.",
        "",
        "| streams | forecasts / due | p50 | p90 | p99 | skipped | p99 x raw (paced) | client behind (ticks) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in results.get("streams", []):
        lines.append(
            f"| {_stream_label(s)} | {s['forecasts']} / {s['expected_forecasts']} | "
            f"{_ms(s.get('p50_ms'))} | {_ms(s.get('p90_ms'))} | {_ms(s.get('p99_ms'))} | "
            f"{s['skipped']} ({s['skipped_fraction']:.1%}) | {_x(_ratio(s.get('p99_ms'), paced['p99_ms']))} | "
            f"{s['client_late_ticks']} |"
        )

    if results.get("wrk"):
        lines += [
            "",
            "## Cross-check: wrk (1 thread, Lua script POSTing the same body) against the load generator",
            "",
            "| c | wrk p50 | wrk p99 | wrk per s | loadgen p50 | loadgen p99 | loadgen per s |",
            "|---|---|---|---|---|---|---|",
        ]
        for w in results["wrk"]:
            r = _find(results["service"], target="http-v1", k=8, concurrency=w["concurrency"])
            lines.append(
                f"| {w['concurrency']} | {_ms(w.get('p50_ms'))} | {_ms(w.get('p99_ms'))} | {_rps(w.get('throughput_rps'))} | "
                f"{_ms(r and r.get('p50_ms'))} | {_ms(r and r.get('p99_ms'))} | {_rps(r and r['throughput_rps'])} |"
                + (f" non-2xx {w['errors']}" if w.get("errors") else "")
            )

    lines += processes_section(results)
    lines += floor_section(results)
    lines += clients_section(results)
    lines += steps_section(results)
    lines += stalls_section(results)
    lines += [""] + model_latency.markdown(results["model_level"], "## Model level (batch 1, one scene)")
    lines += [
        "",
        "## The reference: ONNX Runtime alone",
        "",
        "| K | p50 | p90 | p99 |",
        "|---|---|---|---|",
    ]
    for k, r in sorted(raw.items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {k} | {_ms(r['p50_ms'])} | {_ms(r['p90_ms'])} | {_ms(r['p99_ms'])} |")
    lines.append("")
    lines.append("Throughput, K = 8: " + ", ".join(
        f"{r['callers']} caller{'s' if r['callers'] > 1 else ''} {r['throughput_rps']:.0f}/s"
        for r in results["raw_throughput"]) + ".")
    if results.get("raw_batched"):
        lines.append("")
        lines.append("Several scenes in one call (what micro-batching does with queued requests), K = 8: " + ", ".join(
            f"batch {r['batch']} {r['p50_ms']:.3f} ms ({r['per_request_ms']:.3f} ms per request)"
            for r in results["raw_batched"]) + ".")
    lines += what_we_tried(results)
    return "\n".join(lines) + "\n"


def processes_section(results: dict) -> list[str]:
    """One server process per core against one process, under the same clients."""
    info = results.get("processes")
    if not info or not info["rows"]:
        return []
    alone = ort_alone_rps(results)
    rows = info["rows"]
    lines = [
        "",
        f"## Several server processes: one per core ({info['count']}) against one",
        "",
        "The service with `INTERACT_PROCESSES` = the number of cores against the one process of the service "
        "level, under the same clients: gRPC clients and streams on a channel (connection) each, since one "
        "connection reaches one process (the one-process rows are the service-level runs where the clients "
        "are the same, and runs on that server where they are not). *vs 1 process*: the figure over the "
        "one-process figure of the same row.",
        "",
        "| interface | c | processes | p50 | p99 | per s | per s / ORT alone | per s vs 1 process | "
        "p99 vs 1 process | server CPU per request (us) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if not r.get("target"):
            continue
        one = _find(rows, target=r["target"], concurrency=r["concurrency"], processes=1)
        lines.append(
            f"| {INTERFACES[r['target']]}{', ' + str(r['channels']) + ' channels' if r.get('channels', 1) > 1 else ''} | "
            f"{r['concurrency']} | {r['processes']} | {_ms(r.get('p50_ms'))} | {_ms(r.get('p99_ms'))} | "
            f"{_rps(r['throughput_rps'])} | {r['throughput_rps'] / alone:.0%} | "
            f"{_x(_ratio(r['throughput_rps'], one and one['throughput_rps']))} | "
            f"{_x(_ratio(r.get('p99_ms'), one and one.get('p99_ms')))} | {_rps(r.get('server_cpu_us_per_request'))} |"
            + (f" errors {r['errors']}" if r["errors"] else "")
        )
    lines += [
        "",
        "| streams (120 Hz in, 15 Hz out) | processes | forecasts / due | p50 | p90 | p99 | skipped | client behind (ticks) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in rows:
        if s.get("target"):
            continue
        lines.append(
            f"| {s['streams']}, {s.get('channels', 1)} channels | {s['processes']} | {s['forecasts']} / "
            f"{s['expected_forecasts']} | {_ms(s.get('p50_ms'))} | {_ms(s.get('p90_ms'))} | {_ms(s.get('p99_ms'))} | "
            f"{s['skipped']} ({s['skipped_fraction']:.1%}) | {s['client_late_ticks']} |"
        )
    return lines


def stalls_section(results: dict) -> list[str]:
    """What the machine takes from a thread with nothing else running (``machine_stalls.py``)."""
    stalls = results.get("machine_stalls")
    if not stalls:
        return []
    spin, sleep = stalls["spin"], stalls["sleep"]
    return [
        "",
        "## The machine's own stalls",
        "",
        f"Measured first, with no server running (`benchmarks/machine_stalls.py`, {spin['seconds']:g} s each). "
        f"A thread that never sleeps was off the CPU for more than 1 ms {spin['gaps_over_1ms_per_s']:.1f} times a "
        f"second, more than 10 ms {spin['gaps_over_10ms_per_s']:.1f} times a second (longest "
        f"{spin['longest_ms']:.1f} ms; {spin['lost_fraction']:.1%} of its time lost). A thread sleeping "
        f"{sleep['asked_ms']:g} ms woke late by p50 {sleep['late_p50_ms']:.3f}, p99 {sleep['late_p99_ms']:.3f}, "
        f"p99.9 {sleep['late_p999_ms']:.1f}, max {sleep['late_max_ms']:.1f} ms ({sleep['late_over_10ms_fraction']:.2%} "
        "of its sleeps more than 10 ms late). A forecast that spans such a stall waits for it whatever the "
        "server does, so the p99 of any figure whose requests span several wake-ups carries these stalls.",
    ]


def _section(title: str, text: str, header: list[str]) -> list[str]:
    """A section's heading, its paragraph and a table's header row and rule."""
    return ["", f"## {title}", "", text, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]


def floor_section(results: dict) -> list[str]:
    """The transport alone (``benchmarks/floor_service.py``) beside the service, K = 8."""
    floor = results.get("floor")
    if not floor:
        return []
    raw8 = results["raw"]["8"]["p50_ms"]
    lines = [
        "",
        "## The transport floor: uvicorn and grpc.aio alone",
        "",
        "The same load against `benchmarks/floor_service.py`: one process, uvicorn (httptools, uvloop) with a bare "
        "ASGI app and a grpc.aio `Forecast`, both reading the service's K = 8 request and answering prebuilt bytes "
        "of a K = 8 answer's size, with no validation, model or executor. *service - floor - raw*: what the "
        "service's own code adds at c = 1 beyond the transport and the model (the raw ORT call, "
        f"{raw8:.3f} ms).",
        "",
        "| interface | c | floor p50 | floor p99 | floor per s | floor CPU per request (us) | service p50 | "
        "service - floor - raw (p50) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in floor:
        s = _find(results["service"], target=r["target"], k=8, concurrency=r["concurrency"])
        own = s["p50_ms"] - r["p50_ms"] - raw8 if s and r["concurrency"] == 1 else None
        lines.append(
            f"| {INTERFACES[r['target']]} | {r['concurrency']} | {_ms(r.get('p50_ms'))} | {_ms(r.get('p99_ms'))} | "
            f"{_rps(r['throughput_rps'])} | {_rps(r.get('server_cpu_us_per_request'))} | {_ms(s and s.get('p50_ms'))} | "
            f"{_ms(own) if own is not None else '-'} |"
        )
    if results.get("floor_streams"):
        lines += [
            "",
            "Streams against the same floor (`StreamForecast` answering every due observation with a prebuilt "
            "forecast, no history, no model), one channel, as in the streams section:",
            "",
            "| streams | forecasts / due | floor p50 | floor p90 | floor p99 | service p99 |",
            "|---|---|---|---|---|---|",
        ]
        for r in results["floor_streams"]:
            s = next((x for x in results.get("streams") or [] if x["streams"] == r["streams"] and not x.get("aligned")
                      and x.get("burst", 1) == r.get("burst", 1)), None)
            lines.append(
                f"| {_stream_label(r)} | {r['forecasts']} / {r['expected_forecasts']} | {_ms(r.get('p50_ms'))} | "
                f"{_ms(r.get('p90_ms'))} | {_ms(r.get('p99_ms'))} | {_ms(s and s.get('p99_ms'))} |"
            )
    return lines


SERVERS = {"service": "this service", "strong-peers": "strong peer", "floor": "transport floor"}
CLIENT_NAMES = {"raw": "raw-socket loop", "httpx": "httpx", "stub": "generated stub", "aio": "grpc.aio"}


def client_targets(results: dict) -> list[dict]:
    """The targets measured against the strong peers and the floors, each with the same client."""
    rows = results.get("clients") or []
    if not rows:
        return []
    raw8 = results["raw"]["8"]["p50_ms"]
    out = []

    def at(server, target, client, c):
        return _find(rows, server=server, target=target, client=client, concurrency=c)

    blocks = results.get("c1_gaps")
    for client in ("raw", "httpx"):
        ours, floor = at("service", "http-v1", client, 1), at("floor", "http-v1", client, 1)
        if blocks:
            over = blocks["gaps"]["service"][client]["p50_ms"]
            measured = _blocks_measured(blocks, client)
        elif ours and floor:
            over = ours["p50_ms"] - floor["p50_ms"] - raw8
            measured = f"{over:+.3f} ms ({ours['p50_ms']:.3f} vs floor {floor['p50_ms']:.3f} + raw {raw8:.3f})"
        else:
            continue
        out.append({"target": f"HTTP /v1/forecast, K=8, c=1, {CLIENT_NAMES[client]}: p50 over the floor + raw ORT",
                    "measured": measured, "goal": "<= 0.5 ms", "met": over <= 0.5,
                    "detail": "; ".join(filter(None, [
                        _blocks_detail(blocks, client, ours, floor, raw8),
                        _gapped_detail(results, ours, floor, "http-v1", client) if ours and floor else "",
                        _penalty_detail(results) if client == "httpx" else ""]))})
    ours, peer = at("service", "http-v1", "httpx", 16), at("strong-peers", "http-v1", "httpx", 16)
    floor16 = at("floor", "http-v1", "httpx", 16)
    rounds, sequential = c16_round_ratios(results), _c16_pair(ours, peer, floor16)
    if rounds or sequential:
        out += _c16_targets(results, rounds or [sequential], sequential if rounds else None)
    ours, floor, peer = at("service", "grpc", "aio", 1), at("floor", "grpc", "aio", 1), at("strong-peers", "grpc", "aio", 1)
    if blocks:
        over = blocks["gaps"]["service"]["aio"]["p50_ms"]
        peer_p50 = blocks["p50_ms"].get("strong-peers/aio")
        beaten = peer_p50 is not None and blocks["p50_ms"]["service/aio"] < peer_p50
        measured = f"{_blocks_measured(blocks, 'aio')}; peer {_ms(peer_p50)}"
    elif ours and floor:
        over = ours["p50_ms"] - floor["p50_ms"] - raw8
        beaten = peer is not None and ours["p50_ms"] < peer["p50_ms"]
        measured = (f"{over:+.3f} ms ({ours['p50_ms']:.3f} vs floor {floor['p50_ms']:.3f} + raw {raw8:.3f}; "
                    f"peer {_ms(peer and peer['p50_ms'])})")
    else:
        return out
    out.append({"target": "gRPC Forecast, K=8, c=1, grpc.aio: p50 over the floor + raw ORT, and below the plain peer",
                "measured": measured, "goal": "<= 0.3 ms, below the peer", "met": over <= 0.3 and beaten,
                "detail": "; ".join(filter(None, [
                    _blocks_detail(blocks, "aio", ours, floor, raw8),
                    _gapped_detail(results, ours, floor, "grpc", "aio") if ours and floor else ""]))})
    return out


def _c16_pair(ours: dict | None, peer: dict | None, floor: dict | None) -> dict | None:
    """The service's, the strong peer's and the floor's c = 16 rows, and the service's ratios to the peer."""
    if not ours or not peer or not peer["throughput_rps"]:
        return None
    cpu, peer_cpu = ours.get("server_cpu_us_per_request"), peer.get("server_cpu_us_per_request")
    return {"service": ours, "peer": peer, "floor": floor, "throughput": ours["throughput_rps"] / peer["throughput_rps"],
            "cpu": cpu / peer_cpu if cpu and peer_cpu else None}


def c16_round_ratios(results: dict) -> list[dict]:
    """``_c16_pair`` for each round of ``c16_rounds`` (with its ``round``)."""
    out = []
    for r in sorted({row["round"] for row in results.get("c16_rounds") or ()}):
        by_server = {row["server"]: row for row in results["c16_rounds"] if row["round"] == r}
        pair = _c16_pair(by_server.get("service"), by_server.get("strong-peers"), by_server.get("floor"))
        if pair:
            out.append({**pair, "round": r})
    return out


def _c16_targets(results: dict, pairs: list[dict], one_after_another: dict | None) -> list[dict]:
    """The c = 16 targets against the strong peer: the median over ``pairs`` (the rounds, or the one
    pair measured one server after another), and the floor's bound from the median floor row. With
    rounds, ``one_after_another`` is shown beside them."""
    def median(values):
        values = [x for x in values if x is not None]
        return float(statistics.median(values)) if values else None

    def over(values, unit: str) -> str:
        return f"median of {len(values)} rounds, {min(values):.2f}-{max(values):.2f}{unit}; " if one_after_another else ""

    floors = [pair["floor"] for pair in pairs if pair["floor"]]
    floor = {key: median(f.get(key) for f in floors) for key in ("throughput_rps", "server_cpu_us_per_request")} if floors else None
    ratios = [pair["throughput"] for pair in pairs]
    ratio, peer_rps = median(ratios), median(pair["peer"]["throughput_rps"] for pair in pairs)
    beside = one_after_another or {}
    out = [{"target": "HTTP /v1/forecast, K=8, c=16, httpx: throughput / the strong peer's",
            "measured": f"{ratio:.2f}x ({over(ratios, 'x')}{median(pair['service']['throughput_rps'] for pair in pairs):.0f}/s "
                        f"vs {peer_rps:.0f}/s)",
            "goal": ">= 1.5x", "met": ratio >= 1.5,
            "detail": "; ".join(filter(None, [
                _throughput_bound(results, floor, 1.5 * peer_rps),
                beside and (f"one server after another: {beside['throughput']:.2f}x ({beside['service']['throughput_rps']:.0f}/s "
                            f"vs {beside['peer']['throughput_rps']:.0f}/s)")]))}]
    cpus = [pair["cpu"] for pair in pairs if pair["cpu"] is not None]
    if cpus:
        peer_cpu = median(pair["peer"].get("server_cpu_us_per_request") for pair in pairs)
        ours_cpu = median(pair["service"].get("server_cpu_us_per_request") for pair in pairs)
        out.append({"target": "HTTP /v1/forecast, K=8, c=16, httpx: server CPU per request / the strong peer's",
                    "measured": f"{median(cpus):.2f} ({over(cpus, '')}{ours_cpu:.0f} vs {peer_cpu:.0f} us)",
                    "goal": "<= 0.5", "met": median(cpus) <= 0.5,
                    "detail": "; ".join(filter(None, [
                        _cpu_bound(results, floor, 0.5 * peer_cpu),
                        beside.get("cpu") and (f"one server after another: {beside['cpu']:.2f} "
                                               f"({beside['service']['server_cpu_us_per_request']:.0f} vs "
                                               f"{beside['peer']['server_cpu_us_per_request']:.0f} us)")]))})
    return out


def _blocks_measured(blocks: dict, client: str) -> str:
    """A c = 1 gap from the same-moment blocks: the gap, then the three p50s it comes from."""
    p50 = blocks["p50_ms"]
    return (f"{blocks['gaps']['service'][client]['p50_ms']:+.3f} ms ({p50['service/' + client]:.3f} vs floor "
            f"{p50['floor/' + client]:.3f} + raw {p50['raw']:.3f}, in alternating blocks)")


def _blocks_detail(blocks: dict | None, client: str, ours: dict | None, floor: dict | None, raw8: float) -> str:
    """What the blocks say beside the service's gap: the strong peer's gap, the spread over rounds, and
    the same gap from the rows measured one server after another."""
    if not blocks:
        return ""
    ours_gap = blocks["gaps"]["service"][client]
    parts = [f"the raw call and every server took blocks of {blocks['block']} calls in turn, "
             f"{blocks['rounds']} rounds (`benchmarks/c1_gaps.py`); per round the service's gap was "
             f"{ours_gap['min_ms']:+.3f} to {ours_gap['max_ms']:+.3f} ms"]
    peer = blocks["gaps"].get("strong-peers", {}).get(client)
    if peer:
        parts.append(f"the strong peer, which only parses, runs the model and writes the answer, is {peer['p50_ms']:+.3f} ms "
                     "over the same floor + raw")
    if ours and floor:
        parts.append(f"one server after another: {ours['p50_ms'] - floor['p50_ms'] - raw8:+.3f} ms "
                     f"({ours['p50_ms']:.3f} vs floor {floor['p50_ms']:.3f} + raw {raw8:.3f})")
    return "; ".join(parts)


def _gapped_detail(results: dict, ours: dict, floor: dict, target: str, client: str) -> str:
    """The same comparison against the raw call made with the idle gaps this client leaves."""
    gapped = (results.get("raw_gapped") or {}).get(f"{target}/{client}")
    if not gapped:
        return ""
    over = ours["p50_ms"] - floor["p50_ms"] - gapped["p50_ms"]
    return (f"the raw call after a {gapped['gap_s'] * 1e3:.3f} ms pause (the floor's round trip with this client) takes "
            f"{gapped['p50_ms']:.3f} ms: {over:+.3f} ms over the floor + that")


def _penalty_detail(results: dict) -> str:
    penalty = results.get("client_penalty") or {}
    if "service" not in penalty or "floor" not in penalty:
        return ""
    return ("httpx over the raw loop, call by call: "
            + ", ".join(f"{SERVERS.get(name, name)} {row['penalty_ms']:+.3f} ms" for name, row in penalty.items()))


def _raw_cpu_us(results: dict) -> float | None:
    return results["raw"]["8"].get("cpu_us_per_call")


def _cpu_bound(results: dict, floor: dict | None, goal_us: float) -> str:
    """The least CPU per request any server can spend with this client: the floor's plus the model's."""
    raw_cpu = _raw_cpu_us(results)
    if not floor or not floor.get("server_cpu_us_per_request") or raw_cpu is None:
        return ""
    least = floor["server_cpu_us_per_request"] + raw_cpu
    verdict = "out of reach for any server" if least > goal_us else "within reach"
    return (f"{verdict}: the floor's CPU per request with this client ({floor['server_cpu_us_per_request']:.0f} us) "
            f"+ the raw ORT call's ({raw_cpu:.0f} us) = {least:.0f} us, against the goal's {goal_us:.0f} us")


def _throughput_bound(results: dict, floor: dict | None, goal_rps: float) -> str:
    """The most requests per second any server can answer with this client on these cores: the
    floor's machine time per request (client and server, the cores saturated) plus the model's CPU."""
    raw_cpu = _raw_cpu_us(results)
    cores = results["machine"]["cpus"]
    if not floor or not floor.get("throughput_rps") or raw_cpu is None:
        return ""
    most = cores / (cores / floor["throughput_rps"] + raw_cpu * 1e-6)
    verdict = "out of reach for any server" if most < goal_rps else "within reach"
    return (f"{verdict}: the floor answers {floor['throughput_rps']:.0f}/s with this client on {cores} cores; adding "
            f"only the raw ORT call's CPU ({raw_cpu:.0f} us) leaves at most {most:.0f}/s, against the goal's {goal_rps:.0f}/s")


def clients_section(results: dict) -> list[str]:
    """The service beside the strong peers and the floor, with every client, K = 8."""
    rows = results.get("clients") or []
    if not rows:
        return []
    raw8 = results["raw"]["8"]["p50_ms"]
    lines = _section(
        "Against the strong peers, with the clients people use",
        "`benchmarks/strong_peers.py`: the service a careful engineer writes in an afternoon on the same graph "
        "(FastAPI on uvicorn with uvloop and httptools, no access log: raw body -> orjson -> numpy -> "
        "`session.run` in the thread pool -> orjson; and a plain grpc.aio servicer: protobuf -> numpy -> "
        "`session.run` in the default executor -> protobuf). Neither validates, computes clearance or ranks. "
        "Each server is measured with the raw-socket loop and httpx (one keep-alive client per thread), and "
        "for gRPC with the generated blocking stub (a thread per client) and grpc.aio (one channel), one "
        f"server after the other. *over floor + raw*: p50 minus the floor's with the same client minus the raw "
        f"ORT call ({raw8:.3f} ms).",
        ["server", "interface", "client", "c=1 p50", "c=1 p99", "over floor + raw (c=1)", "c=16 per s", "c=16 p99",
         "CPU per request at c=16 (us)"])
    for server in SERVERS:
        for target, client in loadgen.CLIENT_RUNS:
            one = _find(rows, server=server, target=target, client=client, concurrency=1)
            many = _find(rows, server=server, target=target, client=client, concurrency=16)
            floor = _find(rows, server="floor", target=target, client=client, concurrency=1)
            if not one and not many:
                continue
            over = one["p50_ms"] - floor["p50_ms"] - raw8 if one and floor and server != "floor" else None
            lines.append(
                f"| {SERVERS[server]} | {INTERFACES[target]} | {CLIENT_NAMES[client]} | {_ms(one and one.get('p50_ms'))} | "
                f"{_ms(one and one.get('p99_ms'))} | {'-' if over is None else f'{over:+.3f}'} | "
                f"{_rps(many and many['throughput_rps'])} | {_ms(many and many.get('p99_ms'))} | "
                f"{_rps(many and many.get('server_cpu_us_per_request'))} |"
            )
    return lines + blocks_lines(results) + rounds_lines(results) + penalty_lines(results)


def rounds_lines(results: dict) -> list[str]:
    """``c16_rounds``: c = 16 with httpx, the service, the strong peer and the floor in turn, per round."""
    rounds = c16_round_ratios(results)
    if not rounds:
        return []
    lines = ["", "The same c = 16 comparison in rounds: within each round the service, the strong peer and the floor "
             "each took the same httpx load, one after the other (the first server rotating), so a round's ratios "
             "compare runs seconds apart. The c = 16 targets above are judged on the median over the rounds.", "",
             "| round | this service (per s) | strong peer (per s) | floor (per s) | throughput ratio | "
             "CPU per request: service / peer (us) | CPU ratio |", "|---|---|---|---|---|---|---|"]
    for r in rounds:
        floor = r["floor"]
        lines.append(
            f"| {r['round'] + 1} | {_rps(r['service']['throughput_rps'])} | {_rps(r['peer']['throughput_rps'])} | "
            f"{_rps(floor and floor['throughput_rps'])} | {r['throughput']:.2f}x | "
            f"{_rps(r['service'].get('server_cpu_us_per_request'))} / {_rps(r['peer'].get('server_cpu_us_per_request'))} | "
            f"{'-' if r['cpu'] is None else format(r['cpu'], '.2f')} |")
    return lines


def blocks_lines(results: dict) -> list[str]:
    """``benchmarks/c1_gaps.py``: the c = 1 gaps over the floor + the raw call, all at the same moments."""
    blocks = results.get("c1_gaps")
    if not blocks:
        return []
    p50 = blocks["p50_ms"]
    lines = ["", f"The same c = 1 comparison at the same moments (`benchmarks/c1_gaps.py`): the raw ORT call (in the "
             f"benchmark's process, {p50['raw']:.3f} ms) and every server with every client took blocks of "
             f"{blocks['block']} calls in turn, {blocks['rounds']} rounds, the first {blocks['skip']} of each block "
             "not counted; p50 over the pooled calls. The c = 1 targets above are judged on these. *gap*: p50 minus "
             "the floor's with the same client minus the raw call's; *per round*: the same from each round's blocks.",
             "", "| server | client | p50 | gap over floor + raw | per round |", "|---|---|---|---|---|"]
    for server in SERVERS:
        for client in ("raw", "httpx", "aio"):
            if f"{server}/{client}" not in p50:
                continue
            gap = blocks["gaps"].get(server, {}).get(client)
            spread = f"{gap['min_ms']:+.3f} to {gap['max_ms']:+.3f}" if gap else "-"
            lines.append(f"| {SERVERS[server]} | {CLIENT_NAMES[client]} | {_ms(p50[f'{server}/{client}'])} | "
                         f"{'-' if not gap else format(gap['p50_ms'], '+.3f')} | {spread} |")
    return lines


def penalty_lines(results: dict) -> list[str]:
    """``benchmarks/paired_clients.py``: what httpx costs over the raw loop on each server, call by call."""
    penalty = results.get("client_penalty")
    if not penalty:
        return []
    lines = ["", "What httpx costs each server over the raw-socket loop, measured call by call (every call to the "
             "next server and client in turn, so all see the same moments; `benchmarks/paired_clients.py`, "
             f"{next(iter(penalty.values()))['calls']} calls each). A penalty far above the floor's would be a "
             "stall only ordinary clients trigger; the same penalty everywhere is httpx's own work.", "",
             "| server | raw loop p50 | httpx p50 | httpx penalty |", "|---|---|---|---|"]
    for server, row in penalty.items():
        lines.append(f"| {SERVERS.get(server, server)} | {_ms(row['raw_p50_ms'])} | {_ms(row['httpx_p50_ms'])} | "
                     f"{row['penalty_ms']:+.3f} |")
    return lines


STEP_NAMES = {
    "parse": "parse the body (orjson, depth check)", "resolve": "resolve the model version",
    "decode": "decode into the core's query", "check": "check the arrays (and kinematics)",
    "feeds": "the graph's inputs", "model": "the model, through the executor (inline, as a lone request)",
    "score": "clearances and ranking", "record": "metrics and statistics", "encode": "the answer's JSON",
}


def steps_section(results: dict) -> list[str]:
    """``benchmarks/request_steps.py``: one K = 8 request's steps, each timed alone in process."""
    steps = results.get("request_steps")
    if not steps:
        return []
    total = steps["http_sum_us"]
    lines = _section(
        "Where one request's time goes",
        "`python benchmarks/request_steps.py`: the functions a `POST /v1/forecast` calls, one step at a time "
        "in process, K = 8, each the best of five rounds (microseconds). The raw `session.run` on the same "
        f"feeds: {steps['raw_model_us']:.0f} us. gRPC decodes protobuf in {steps['grpc_us']['decode']:.0f} us "
        f"and encodes its answer in {steps['grpc_us']['encode']:.0f} us instead of the JSON steps; the core's "
        "steps are the same.", ["step", "us", "share"])
    for key, us in steps["http_us"].items():
        lines.append(f"| {STEP_NAMES.get(key, key)} | {us:.0f} | {us / total:.0%} |")
    lines.append(f"| all steps | {total:.0f} | 100% |")
    return lines + server_steps_table(results.get("server_steps"))


def server_steps_table(runs: list[dict] | None) -> list[str]:
    """``benchmarks/server_steps.py``: the same steps timed inside the running server under load."""
    if not runs:
        return []
    from benchmarks.server_steps import STEP_NAMES as NAMES

    heads = [f"{INTERFACES[r['target']]}, c={r['concurrency']} ({r['client']})" for r in runs]
    lines = [
        "",
        "The same steps inside the running server, under load (`python benchmarks/server_steps.py`: the server "
        "with each step's functions timed by the CPU time of the thread that ran them, driven by `loadgen.py`; "
        "microseconds of CPU per answered request). *loop outside the steps*: the event loop thread's CPU "
        "beyond the timed steps it ran: uvicorn or grpc.aio, the middlewares, the hand-off to the inference "
        "thread and back. The model runs on the loop's thread for a lone HTTP request, on the inference "
        "thread otherwise.",
        "",
        "| | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(runs),
    ]
    for step, name in NAMES.items():
        lines.append(f"| {name} | " + " | ".join(f"{r['steps_us'][step]:.0f}" for r in runs) + " |")
    rows = (
        ("loop outside the steps", lambda r: f"{r['loop_outside_steps_us']:.0f}"),
        ("the event loop thread, in all", lambda r: f"{r['loop_thread_us']:.0f}"),
        ("the inference thread, in all", lambda r: f"{r['inference_thread_us']:.0f}"),
        ("the process, every thread", lambda r: f"{r['process_us']:.0f}"),
        ("garbage collections (generation 0 / 1 / 2)", lambda r: " / ".join(str(r["collections"][g]) for g in "012")),
        ("requests/s", lambda r: f"{r['throughput_rps']:.0f}"),
    )
    for name, cell in rows:
        lines.append(f"| {name} | " + " | ".join(cell(r) for r in runs) + " |")
    return lines


def what_we_tried(results: dict) -> list[str]:
    lines = ["", "## What we tried", ""]
    if results.get("sweep"):
        rounds = len(results["sweep"][0]["rounds"])
        lines += [
            f"Server settings, each on a fresh server, K = 8, measured in {rounds} round(s) (every setting once per "
            "round). Each cell: the mean over the rounds, and the range. Mean batch: requests per ONNX Runtime call.",
            "",
            "| setting | HTTP c=1 p50 | HTTP c=1 p99 | HTTP c=16 per s | HTTP c=16 p99 | gRPC c=16 per s | mean batch | "
            "server CPU per request, HTTP c=16 (us) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for s in results["sweep"]:
            def cell(target, c, key, fmt=_ms):
                values = [r.get(key) for round_ in s["rounds"] for r in round_["runs"]
                          if r["target"] == target and r["concurrency"] == c and r.get(key) is not None]
                if not values:
                    return "-"
                mean = sum(values) / len(values)
                return fmt(mean) if len(values) == 1 else f"{fmt(mean)} ({fmt(min(values))}-{fmt(max(values))})"

            batches = [r["mean_batch"] for r in s["rounds"] if r["mean_batch"] is not None]
            env = ", ".join(f"`{k}={v}`" for k, v in s["env"].items()) or "shipped defaults"
            lines.append(
                f"| {s['name']} ({env}) | {cell('http-v1', 1, 'p50_ms')} | {cell('http-v1', 1, 'p99_ms')} | "
                f"{cell('http-v1', 16, 'throughput_rps', _rps)} | {cell('http-v1', 16, 'p99_ms')} | "
                f"{cell('grpc', 16, 'throughput_rps', _rps)} | "
                f"{format(sum(batches) / len(batches), '.2f') if batches else '-'} | "
                f"{cell('http-v1', 16, 'server_cpu_us_per_request', _rps)} |"
            )
    if results.get("int8"):
        lines += [
            "",
            "int8 graph (dynamic quantisation of the MatMul weights, `benchmarks/quantized.py`), raw ORT p50:",
            "",
            "| K | fp32 | int8 | int8 / fp32 |",
            "|---|---|---|---|",
        ]
        for r in results["int8"]:
            lines.append(f"| {r['k']} | {_ms(r['fp32_p50_ms'])} | {_ms(r['int8_p50_ms'])} | {_x(r['int8_over_fp32'])} |")
    if results.get("codecs"):
        lines += [
            "",
            "Costs outside the model, in process, median microseconds (`benchmarks/codecs.py`):",
            "",
            "| step | K | before | after |",
            "|---|---|---|---|",
        ]
        for r in results["codecs"]:
            before = "-" if r["before_us"] is None else f"{r['before_us']:.1f}"
            lines.append(f"| {r['step']} | {r['k'] or '-'} | {before} | {r['after_us']:.1f} |")
    notes = Path(__file__).with_name("latency_notes.md")
    if notes.exists():
        lines += ["", notes.read_text().strip()]
    return lines


# --- plot --------------------------------------------------------------------------------------------


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (lat, thr, ks) = plt.subplots(1, 3, figsize=(16, 4.8))
    peer = results.get("peer") or []
    series = [(INTERFACES[t], [r for r in results["service"] if r["target"] == t and r["k"] == 8]) for t in INTERFACES]
    series.append(("peer", [r for r in peer if r["k"] == 8]))
    for name, rows in series:
        rows = sorted((r for r in rows if r.get("p50_ms")), key=lambda r: r["concurrency"])
        if not rows:
            continue
        c = [r["concurrency"] for r in rows]
        (line,) = lat.plot(c, [r["p50_ms"] for r in rows], marker="o", label=f"{name} p50")
        lat.plot(c, [r["p99_ms"] for r in rows], marker="x", linestyle="--", color=line.get_color(), label=f"{name} p99")
        thr.plot(c, [r["throughput_rps"] for r in rows], marker="o", label=name, color=line.get_color())
    lat.axhline(results["raw"]["8"]["p50_ms"], color="black", linewidth=1, label="raw ORT p50")
    thr.axhline(ort_alone_rps(results), color="black", linewidth=1, label="ONNX Runtime alone")
    for axis, title, ylabel in ((lat, "Latency, K = 8", "ms"), (thr, "Throughput, K = 8", "forecasts / s")):
        axis.set_xscale("log", base=2)
        axis.set_yscale("log")
        axis.set_xlabel("concurrent clients")
        axis.set_ylabel(ylabel)
        axis.set_title(title)
        axis.grid(True, which="both", alpha=0.3)
    lat.legend(fontsize=6, ncol=2)
    thr.legend(fontsize=7)
    raw = results["raw"]
    kk = sorted(int(k) for k in raw)
    ks.plot(kk, [raw[str(k)]["p50_ms"] for k in kk], marker="o", color="black", label="raw ORT")
    for name, target, rows in (("HTTP /v1/forecast", "http-v1", results["service"]),
                               ("HTTP /v1/forecast, binary answer", "http-v1-binary", results["service"]),
                               ("gRPC Forecast", "grpc", results["service"]), ("peer", "http-v1", peer)):
        points = sorted(((r["k"], r["p50_ms"]) for r in rows if r["target"] == target and r["concurrency"] == 1
                         and r.get("p50_ms")), key=lambda p: p[0])
        if points:
            ks.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=name)
    ks.set_xscale("log", base=2)
    ks.set_yscale("log")
    ks.set_xlabel("candidates K")
    ks.set_ylabel("p50 ms, c = 1")
    ks.set_title("End to end against K")
    ks.grid(True, which="both", alpha=0.3)
    ks.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(results: dict, out: Path) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    results["targets"] = targets(results)
    png = out.with_suffix(".png")
    plot(results, png)
    out.write_text(markdown(results, png.name))
    out.with_suffix(".json").write_text(json.dumps(results, indent=1, default=str) + "\n")
