"""What the NAV420 plausibility check costs the tick: ``NavPlausibility.check`` per sample.

    python -m tools.dev.bench_navcheck [--samples 20000] [--repeats 7]

Honest packets of a rover driving north at 1.5 m/s (the default noise model, through
the real codec), prepared first; then timed: each sample checked in turn, as the
intake does, one a tick. Prints the median and the spread over the repeats, in
microseconds per sample.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from roverd.loop.navcheck import NavLimits, NavPlausibility
from tools.dev.nav_consistency import straight_stream


def per_sample_us(samples: list, repeats: int) -> list[float]:  # type: ignore[type-arg]
    out = []
    for _ in range(repeats):
        check = NavPlausibility(NavLimits()).check
        t0 = time.perf_counter()
        for k, sample in enumerate(samples):
            check(sample, 100.0 + 0.01 * k, may_reanchor=False)
        out.append((time.perf_counter() - t0) / len(samples) * 1e6)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    samples = list(straight_stream(args.samples / 100.0))
    times = per_sample_us(samples, args.repeats)
    print(
        json.dumps(
            {
                "samples": len(samples),
                "median_us": round(statistics.median(times), 2),
                "min_us": round(min(times), 2),
                "max_us": round(max(times), 2),
            }
        )
    )


if __name__ == "__main__":
    main()
