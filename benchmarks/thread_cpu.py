"""Where a process's CPU goes, thread by thread, on each thread's own CPU clock: a cProfile per
thread timed by ``time.thread_time``, merged into one pstats file when the process exits. Time
a thread spent preempted (another job on the core) is not counted, so the attribution holds on
a loaded machine; the profiler's own cost per call inflates call-heavy code, so read shares,
not seconds (docs/lockstep.md, "CPU per control period").

    python benchmarks/thread_cpu.py OUT.prof -m sitl_mock --lockstep --mission M ...
    python benchmarks/thread_cpu.py OUT.prof -m gcs.cli run M --headless --lockstep --connect URL
    python benchmarks/thread_cpu.py --report OUT.prof [FILE:FUNCTION ...]

The first two run a module under the profiler (a lockstep flight with its mock as a separate
process, as `gcs run --connect` flies it); ``--report`` prints the cumulative CPU of each
``FILE:FUNCTION`` (a file name's tail and a function name, e.g. ``tracking.py:_step``) as a
share of the profile's total, or the 25 functions of most own time without arguments. A
benchmark, not a test: it asserts nothing.
"""

from __future__ import annotations

import atexit
import cProfile
import pstats
import runpy
import sys
import threading
import time

_PROFILES: list[cProfile.Profile] = []
_LOCK = threading.Lock()


def _profiled_run(self: threading.Thread, _run=threading.Thread.run) -> None:
    prof = cProfile.Profile(time.thread_time)
    with _LOCK:
        _PROFILES.append(prof)
    prof.enable()
    try:
        _run(self)
    finally:
        prof.disable()


def _dump(path: str) -> None:
    merged: pstats.Stats | None = None
    for prof in list(_PROFILES):
        prof.disable()  # a daemon thread still running: its profile as it stands
        try:
            stats = pstats.Stats(prof)
        except TypeError:  # a thread that never ran a profiled call
            continue
        if merged is None:
            merged = stats
        else:
            merged.add(stats)
    if merged is not None:
        merged.dump_stats(path)


def profile_module(out: str, module: str, argv: list[str]) -> None:
    """Run ``module`` as ``__main__`` with ``argv``, every thread profiled; write ``out``."""
    threading.Thread.run = _profiled_run  # type: ignore[method-assign]
    main = cProfile.Profile(time.thread_time)
    _PROFILES.append(main)
    atexit.register(_dump, out)
    sys.argv = [module, *argv]
    main.enable()
    runpy.run_module(module, run_name="__main__", alter_sys=True)  # its exit code stays its own


def report(path: str, wanted: list[str]) -> None:
    """The shares of ``wanted`` (``FILE:FUNCTION``) in the profile at ``path``."""
    stats = pstats.Stats(path)
    total = stats.total_tt  # type: ignore[attr-defined]
    print(f"{path}: {total:.2f} s of CPU profiled")
    if not wanted:
        stats.sort_stats("tottime").print_stats(25)
        return
    table = stats.stats  # type: ignore[attr-defined]
    for item in wanted:
        tail, _, name = item.rpartition(":")
        cum = sum(ct for (f, _line, fn), (_cc, _nc, _tt, ct, _callers) in table.items()
                  if fn == name and f.endswith(tail))
        print(f"{item:50s} {cum:8.3f} s {100.0 * cum / total:6.1f} %")


def main() -> None:
    args = sys.argv[1:]
    if args[:1] == ["--report"] and len(args) >= 2:
        report(args[1], args[2:])
    elif len(args) >= 3 and args[1] == "-m":
        profile_module(args[0], args[2], args[3:])
    else:
        print(__doc__, file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
