"""Controller step-time benchmark; prints one JSON object.

Times ``PathController.step`` alone (no plant, no I/O) on a realistic loop: one AUP flying a
back-and-forth pattern (8 lines, 4 observation points per leg) in 8 m/s wind, its positions
taken from a closed-loop run recorded beforehand, so the measured steps see the same mix of
tracking, corners and way-point switches as a flight. Reports the median and p99 of the step
time and a back-of-envelope capacity: how many AUPs one process could step at 50 Hz if stepping
were all it did (``1 / (50 Hz * p99)``) and with the given CPU share left for everything else
(decoding telemetry, encoding setpoints, the event loop). The real over-UDP number needs
``gcs.link.endpoint`` and comes from the ``haucs fly`` benchmark.

Run: ``python tests/bench/control_bench.py [--steps 20000] [--variant smc] [--share 0.25]``
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from typing import Any

from gcs.flight.control import VARIANTS, PathController, ReferencePath, Variant
from gcs.planning.coverage import observation_points

LOOP_HZ = 50.0
DT_S = 1.0 / LOOP_HZ


def pattern(lines: int = 8, length_m: float = 80.0, swath_m: float = 10.0) -> ReferencePath:
    mains: list[tuple[float, float]] = []
    for i in range(lines):
        a, b = (-i * swath_m, 0.0), (-i * swath_m, length_m)
        mains += [a, b] if i % 2 == 0 else [b, a]
    wps = observation_points(mains, 4)
    return ReferencePath.build([p for p, _ in wps], [k for _, k in wps])


def record_positions(ctrl: PathController, steps: int) -> list[tuple[float, float]]:
    """Closed loop on a first-order (0.3 s) plant in 8 m/s wind; restarts when the path ends."""
    wind = (8.0 * math.cos(math.radians(200)), 8.0 * math.sin(math.radians(200)))
    alpha = 1.0 - math.exp(-DT_S / 0.3)
    out: list[tuple[float, float]] = []
    while len(out) < steps:
        p = list(ctrl.path.points_n_e_m[0])
        v = [0.0, 0.0]
        state = ctrl.initial_state()
        for k in range(steps - len(out)):
            out.append((p[0], p[1]))
            cmd, state, d = ctrl.step(k * DT_S, (p[0], p[1]), state)
            if d.done:
                break
            v = [v[i] + (cmd[i] - v[i]) * alpha for i in (0, 1)]
            p = [p[i] + (v[i] + wind[i]) * DT_S for i in (0, 1)]
    return out


def bench(variant: Variant, steps: int, share: float) -> dict[str, Any]:
    ctrl = PathController(pattern(), variant=variant)
    positions = record_positions(ctrl, steps)
    times_s: list[float] = []
    state = ctrl.initial_state()
    clock = time.perf_counter
    for k, pos in enumerate(positions):
        t0 = clock()
        _, state, d = ctrl.step(k * DT_S, pos, state)
        times_s.append(clock() - t0)
        if d.done:
            state = ctrl.initial_state()
    times_s.sort()
    median_s = statistics.median(times_s)
    p99_s = times_s[min(len(times_s) - 1, int(0.99 * len(times_s)))]
    budget_s = 1.0 / LOOP_HZ
    return {
        "variant": variant,
        "steps": len(times_s),
        "waypoints": len(ctrl.path.points_n_e_m),
        "step_median_us": round(median_s * 1e6, 2),
        "step_p99_us": round(p99_s * 1e6, 2),
        "step_max_us": round(times_s[-1] * 1e6, 2),
        "aups_at_50hz_step_only": int(budget_s / p99_s),
        f"aups_at_50hz_with_{round(share * 100)}pct_cpu_for_control": int(share * budget_s / p99_s),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--variant", choices=(*VARIANTS, "all"), default="all")
    ap.add_argument(
        "--share",
        type=float,
        default=0.25,
        help="CPU share assumed for control steps (the rest: I/O and codecs)",
    )
    args = ap.parse_args(argv)
    variants: tuple[Variant, ...] = VARIANTS if args.variant == "all" else (args.variant,)
    result = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "loop_hz": LOOP_HZ,
        "results": [bench(v, args.steps, args.share) for v in variants],
    }
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
