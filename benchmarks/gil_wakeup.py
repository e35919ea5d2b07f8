"""How long a woken control thread waits for the GIL behind other threads' Python work, at
two switch intervals: the mechanism behind a fleet station's late steps (one process, every
vehicle's threads).

    python benchmarks/gil_wakeup.py [--busy N] [--periods P] [--intervals 0.005,0.001,0.0005]

A "vehicle" thread is woken every 50 ms (a Condition notified by a timer thread, as the
link's receive thread notifies the control loop of a new state) and records the wall ms from
the notify to running. ``--busy`` other threads stand for the other vehicles' telemetry
decoding and records: each runs pure-Python work in bursts of 2 ms with 3 ms pauses. Printed
per switch interval: the wake-up latency median, p99 and max (ms). (Python's default is 5 ms;
a station's :class:`gcs.engine.FlightSession` sets 1 ms when it connects.) A benchmark, not a test:
it asserts nothing; the figures go to docs/fleet.md with the load average beside them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time


def _busy(stop: threading.Event) -> None:
    while not stop.is_set():
        end = time.perf_counter() + 0.002
        x = 0
        while time.perf_counter() < end:
            for i in range(200):
                x += i * i
        time.sleep(0.003)


def measure(interval_s: float, n_busy: int, periods: int) -> list[float]:
    """Wake-up latencies (ms) of ``periods`` notifies at ``interval_s`` with ``n_busy``
    busy threads."""
    sys.setswitchinterval(interval_s)
    stop = threading.Event()
    cond = threading.Condition()
    stamps: list[float] = []
    lat: list[float] = []
    busy = [threading.Thread(target=_busy, args=(stop,), daemon=True) for _ in range(n_busy)]
    for th in busy:
        th.start()

    def control() -> None:
        with cond:
            while len(lat) < periods:
                n = len(stamps)
                while len(stamps) == n and not stop.is_set():
                    cond.wait(1.0)
                if stop.is_set():
                    return
                lat.append((time.perf_counter() - stamps[-1]) * 1000.0)

    ctl = threading.Thread(target=control, daemon=True)
    ctl.start()
    for _ in range(periods):
        time.sleep(0.05)
        with cond:
            stamps.append(time.perf_counter())
            cond.notify()
    ctl.join(5.0)
    stop.set()
    for th in busy:
        th.join(5.0)
    return lat


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--busy", type=int, default=8, help="threads doing Python work")
    ap.add_argument("--periods", type=int, default=200, help="wake-ups per interval")
    ap.add_argument("--intervals", default="0.005,0.001,0.0005", help="switch intervals, s")
    ns = ap.parse_args(argv)
    default = sys.getswitchinterval()
    print(f"load {os.getloadavg()[0]:.1f}; {ns.busy} busy threads; {ns.periods} wake-ups")
    print("| switch interval ms | median ms | p99 ms | max ms |")
    print("|---|---|---|---|")
    for iv in (float(x) for x in ns.intervals.split(",")):
        lat = sorted(measure(iv, ns.busy, ns.periods))
        p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
        print(f"| {iv * 1000:g} | {statistics.median(lat):.2f} | {p99:.2f} | {lat[-1]:.2f} |")
    sys.setswitchinterval(default)
    print(f"load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
