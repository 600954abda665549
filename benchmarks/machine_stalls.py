"""How often this machine takes the CPU away from a thread that wants it, with nothing else running.

    python benchmarks/machine_stalls.py --seconds 5

Two probes, one after the other, before any server starts:

- *spin*: a thread that never sleeps reads the clock in a loop; a gap between two reads longer than
  1 ms is time it was not running (the kernel or the hypervisor ran something else).
- *sleep*: a thread sleeps 2 ms at a time; how much later than asked it wakes up.

A latency percentile cannot be lower than what these show at the same rank: a forecast that spans
a stall waits for it whatever the server does. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

SLEEP_S = 0.002


def spin(seconds: float) -> dict:
    gaps = []
    last = time.perf_counter()
    end = last + seconds
    while last < end:
        now = time.perf_counter()
        if now - last > 1e-3:
            gaps.append((now - last) * 1e3)
        last = now
    gaps_ms = np.asarray(gaps)
    return {
        "seconds": seconds,
        "gaps_over_1ms_per_s": float(np.sum(gaps_ms > 1) / seconds),
        "gaps_over_5ms_per_s": float(np.sum(gaps_ms > 5) / seconds),
        "gaps_over_10ms_per_s": float(np.sum(gaps_ms > 10) / seconds),
        "longest_ms": float(gaps_ms.max()) if len(gaps_ms) else 0.0,
        "lost_fraction": float(gaps_ms.sum() / 1e3 / seconds),
    }


def sleep(seconds: float) -> dict:
    late = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        started = time.perf_counter()
        time.sleep(SLEEP_S)
        late.append(time.perf_counter() - started - SLEEP_S)
    ms = np.asarray(late) * 1e3
    p50, p99, p999 = np.percentile(ms, [50, 99, 99.9])
    return {"seconds": seconds, "sleeps": len(ms), "asked_ms": SLEEP_S * 1e3, "late_p50_ms": float(p50),
            "late_p99_ms": float(p99), "late_p999_ms": float(p999), "late_max_ms": float(ms.max()),
            "late_over_10ms_fraction": float(np.mean(ms > 10))}


def measure(seconds: float = 5.0) -> dict:
    return {"spin": spin(seconds), "sleep": sleep(seconds)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each probe")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
