"""Where a frame set's time goes (issue 22): the default chain under py-spy,
every thread, on three recorded flights, one per scene (survey profile, 12
frame sets, 1280x960, from the flight cache as benchmarks/realtime.py
renders them).

    .venv/bin/python benchmarks/profile_chain.py [--flights farmland:survey:1 ...] [--top 12] [--rate 200] [--threads]

Runs ``clearance onboard run --source FLIGHT --json`` under ``py-spy record
--threads --format raw`` (samples of every Python thread; a thread waiting
on a lock or a queue is idle and not counted). Prints, per flight, the
runner's wall and CPU time per frame set, each thread's share of the busy
samples (reader: PNG decoding; perception: the chain; main: judge and
commit; pair / segment: the chain's helper threads), and the product
functions with the most samples, each sample given to the innermost
function of ours on its stack (OpenCV, NumPy and SQLite time goes to the
function that called them). A sample is one thread busy for 1 / rate s,
so on 2 cores the shares are of thread time, not of wall time.
"""
from __future__ import annotations

import argparse
import collections
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT = ("farmland:survey:1", "village:survey:2", "riverhill:survey:3")
OURS = ("clearance_engine/", "onboard/", "plugins/", "fixtures/")
# the innermost frame of a thread that waits: not work
IDLE = ("wait (threading.py", "_wait_for_tstate_lock", "get (queue.py", "acquire", "select (", "sleep")


def thread_kind(name: str) -> str:
    for kind in ("frame-reader", "perception", "pair", "segment", "sgbm-right"):
        if kind in name:
            return kind
    return "main" if "MainThread" in name else "other"


def _function(frame: str) -> str:
    """``func (path)`` of a py-spy frame ``func (path:line)``, the path from
    the package folder on (line numbers dropped: one row per function)."""
    m = re.match(r"(.*) \((.*?)(?::\d+)?\)$", frame)
    if m is None:
        return frame
    path = m.group(2)
    for p in OURS:
        if p in path:
            path = p + path.split(p, 1)[1]
            break
    return f"{m.group(1)} ({path})"


def busy_samples(raw: Path) -> tuple[collections.Counter, collections.Counter]:
    """(samples per thread kind, samples per product function) of a py-spy
    raw file; idle samples left out."""
    threads, funcs = collections.Counter(), collections.Counter()
    for line in raw.read_text(encoding="utf-8").splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        frames = stack.split(";")
        if len(frames) < 2 or any(k in frames[-1] for k in IDLE):
            continue
        n = int(count)
        threads[thread_kind(frames[0])] += n
        ours = [f for f in frames[1:] if "site-packages" not in f and any(f"({p}" in f or f"/{p}" in f
                                                                       for p in OURS)]
        funcs[_function(ours[-1] if ours else frames[-1])] += n
    return threads, funcs


def profile(spec: str, top: int, rate: int, work: Path) -> None:
    from benchmarks.realtime import flight_path

    scene, profile_name, seed = spec.split(":")
    flight = flight_path(scene, profile_name, int(seed))
    exe = Path(sys.executable).with_name("clearance")
    spy = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or shutil.which("py-spy")
    if spy is None:
        raise SystemExit("py-spy is not installed (pip install py-spy; it is in the dev extra)")
    raw = work / f"{scene}.txt"
    res = subprocess.run([spy, "record", "--threads", "--format", "raw", "--rate", str(rate), "--nonblocking",
                          "-o", str(raw), "--", str(exe), "onboard", "run", "--source", str(flight),
                          "--db", str(work / f"{scene}.db"), "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"py-spy on {flight}: exit {res.returncode}\n{res.stderr[-2000:]}")
    # py-spy writes its own lines around the run's: the summary is the JSON object
    out = res.stdout
    s = json.JSONDecoder().raw_decode(out[out.index("{"):])[0]
    n = max(1, s["judged"])
    threads, funcs = busy_samples(raw)
    total = sum(threads.values()) or 1
    print(f"\n## {spec}: {s['wall_s'] / n:.3f} s wall, {s['cpu_s'] / n:.3f} s CPU per frame set "
          f"({s['judged']} judged; under py-spy)")
    print("threads, share of busy samples: " + ", ".join(f"{k} {v / total:.0%}" for k, v in threads.most_common()))
    print("\n| function | share of busy samples |\n|---|---|")
    for name, v in funcs.most_common(top):
        print(f"| `{name}` | {v / total:.0%} |")


def thread_cpu(spec: str) -> None:
    """CPU per frame set of each thread (ms), read from /proc/self/task while
    one replay runs in this process (not under py-spy): the kernel's own
    account, where py-spy counts a runnable thread waiting for a core as
    busy. Threads outside Python (OpenCV, BLAS pools) are "native"."""
    import os
    import threading
    import time

    from benchmarks.realtime import flight_path
    from clearance_engine.onboard.run import run_flight

    scene, profile_name, seed = spec.split(":")
    flight = flight_path(scene, profile_name, int(seed))
    tick = os.sysconf("SC_CLK_TCK")

    def cpu_by_tid() -> dict[str, float]:
        out = {}
        for tid in os.listdir("/proc/self/task"):
            try:
                stat = Path(f"/proc/self/task/{tid}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            out[tid] = (int(fields[11]) + int(fields[12])) / tick      # utime + stime
        return out

    seen: dict[str, tuple[str, float]] = {}
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            names = {str(t.native_id): thread_kind(t.name) for t in threading.enumerate()}
            for tid, cpu in cpu_by_tid().items():
                kind = names.get(tid, seen.get(tid, ("native",))[0])
                seen[tid] = (kind, max(cpu, seen.get(tid, (kind, 0.0))[1]))
            time.sleep(0.02)

    base = cpu_by_tid()
    sampler = threading.Thread(target=sample, name="sampler", daemon=True)
    sampler.start()
    with tempfile.TemporaryDirectory(prefix="threads-") as tmp:
        s = run_flight(flight, Path(tmp) / "t.db")
    stop.set()
    sampler.join()
    per: collections.Counter = collections.Counter()
    for tid, (kind, cpu) in seen.items():
        per[kind] += cpu - base.get(tid, 0.0)
    per.pop("other", None)                   # the sampler itself
    n = max(1, s.judged)
    print(f"\n{spec}: CPU per frame set by thread (ms, /proc): " + ", ".join(
        f"{k} {1000 * v / n:.0f}" for k, v in per.most_common() if v > 0)
        + f"; wall {s.wall_s / n:.3f} s/fs")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=list(DEFAULT), metavar="SCENE:PROFILE:SEED")
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--rate", type=int, default=200, help="samples per second per thread")
    ap.add_argument("--threads", action="store_true",
                    help="only each thread's CPU per frame set (from /proc, no py-spy)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="profile-") as tmp:
        for spec in args.flights:
            if args.threads:
                thread_cpu(spec)
            else:
                profile(spec, args.top, args.rate, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
