"""Where a first run's compile time goes: every numba compile of one `vbake` command, timed.

Runs a `vbake` command in this process with numba's event API listening to
``numba:compile`` (fired only when a function is compiled, not when it is loaded from
the cache) and prints, per compiled function, how often it compiled, its inclusive time
(with the functions it compiled on the way) and its own time (without them), then the
command's wall and CPU time. By default on an empty numba cache (a new temporary
directory); ``--cache DIR`` uses (and fills) DIR instead, so a second run with the
same DIR shows what still compiles when the cache is warm (it should be nothing).

    python tools/compile_times.py [--cache DIR] [--top N] -- bake samples/room/scene.toml -o room.glb
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", help="numba cache directory (default: a new empty one)")
    ap.add_argument("--top", type=int, default=25, help="rows of the table (default 25)")
    ap.add_argument("--callers", action="store_true",
                    help="name, for each function, the ones whose compile compiled it")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="vbake's arguments, after --")
    args = ap.parse_args(argv)
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if "numba" in sys.modules:
        raise SystemExit("numba is already imported: NUMBA_CACHE_DIR would not take effect")
    os.environ["NUMBA_CACHE_DIR"] = args.cache or tempfile.mkdtemp(prefix="vbake-numba-")

    from numba.core import event

    stats: dict[str, list[float]] = {}   # name: [count, inclusive, own]
    callers: dict[str, set] = {}          # name: the functions being compiled around it
    stack: list[list] = []               # [name, start, time spent in nested compiles]

    class Listener(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
            if stack:
                callers.setdefault(name, set()).add(stack[-1][0])
            stack.append([name, time.perf_counter(), 0.0])

        def on_end(self, ev):
            name, t0, nested = stack.pop()
            dt = time.perf_counter() - t0
            row = stats.setdefault(name, [0, 0.0, 0.0])
            row[0] += 1
            row[1] += dt
            row[2] += dt - nested
            if stack:
                stack[-1][2] += dt

    event.register("numba:compile", Listener())
    from cli.main import main as vbake

    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    status = vbake(cmd)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)

    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])
    total_own = sum(r[2] for r in stats.values())
    print(f"\n{'own s':>8} {'incl s':>8} {'n':>3}  function (compiled in this run)")
    for name, (cnt, inc, own) in rows[:args.top]:
        print(f"{own:8.2f} {inc:8.2f} {cnt:3d}  {name}")
        if args.callers and name in callers:
            print(f"{'':23}from {', '.join(sorted(callers[name]))}")
    if len(rows) > args.top:
        rest = sum(r[1][2] for r in rows[args.top:])
        print(f"{rest:8.2f} {'':8} {'':3}  ({len(rows) - args.top} more)")
    print(f"compiles: {sum(int(r[0]) for r in stats.values())} of {len(stats)} functions, "
          f"{total_own:.1f} s; command: {wall:.1f} s wall, {cpu:.1f} s CPU, exit {status}; "
          f"load average {os.getloadavg()[0]:.2f}")
    return status


if __name__ == "__main__":
    sys.exit(main())
