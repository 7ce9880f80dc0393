"""Real time at 5 Hz (issue 22): seconds per frame set of `clearance onboard run`,
this tree against an older commit, side by side in one run.

Six recorded flights (farmland, village, riverhill x survey, published;
12 frame sets each, 1280x960; rendered on first use into the flight cache,
fixtures.sim.cached_flight) are replayed unpaced by both versions, A then
B then A then B..., each run a fresh process and store. Per run: the
runner's wall time (``wall_s`` of the --json summary: from the runner's
start, so the CLI's import and start-up are not counted) divided by the
frame sets, the per-frame-set p95 processing latency, each stage's median
and the measurement count (accuracy must not move). Then, with --paced, each
flight replayed at its recorded rate (5 Hz within a key frame, 3 s of
flight between key frames): frame sets dropped.

    .venv/bin/python benchmarks/realtime.py [--baseline REV] [--repeats 3] [--paced] [--flights S:P:N ...]

--baseline REV: a git revision; it is checked out into a temporary
worktree and installed as a wheel into a temporary venv that borrows this
venv's dependencies (so only our code differs). Without it, only this tree.
CPU s/fs: the whole process's CPU time (every thread, start-up included,
from the child's rusage) per frame set: on 2 cores the wall time per frame
set cannot fall below half of it.
Targets: <= 0.20 s per frame set and p95 <= 0.30 s on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
FLIGHTS = [(scene, profile, seed) for scene, seed in (("farmland", 1), ("village", 2), ("riverhill", 3))
           for profile in ("survey", "published")]
TARGET_S, TARGET_P95_S = 0.20, 0.30


def flight_path(scene: str, profile: str, seed: int, keyframes: int = 6, per_keyframe: int = 2) -> Path:
    from fixtures.sim import cached_flight
    return cached_flight(scene, seed=seed, profile=profile, keyframes=keyframes,
                         frames_per_keyframe=per_keyframe, scale=1.0, masks=True)


def baseline_exe(rev: str, work: Path) -> Path:
    """`clearance` of revision ``rev``: a worktree, a wheel, a venv whose
    dependencies are this venv's (a .pth line), so only our code differs."""
    tree, wheels, venv = work / "tree", work / "wheels", work / "venv"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(tree), rev],
                   check=True, capture_output=True)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    str(tree), "-w", str(wheels)], check=True, capture_output=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "borrowed_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n", encoding="utf-8")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", *map(str, wheels.glob("*.whl"))],
                   check=True, capture_output=True)
    return venv / "bin" / "clearance"


def run_once(exe: Path, flight: Path, db: Path, *extra: str) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run([str(exe), "onboard", "run", "--source", str(flight), "--db", str(db), "--json",
                          *extra], capture_output=True, text=True, env=env, cwd=str(db.parent))
    if res.returncode != 0:
        raise SystemExit(f"{exe} on {flight}: exit {res.returncode}\n{res.stderr[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    s = json.loads(res.stdout)
    n = max(1, s["judged"] + sum(s["degraded"].values()))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"s_per_fs": s["wall_s"] / n, "p95_s": s["total_latency_s"]["p95"], "measurements": s["measurements"],
            "cpu_per_fs": cpu / n,
            "stages": {k: v["median"] for k, v in s["stage_latency_s"].items()}, "dropped": s["dropped"]}


def median_of(runs: list[dict]) -> dict:
    return {"s_per_fs": statistics.median(r["s_per_fs"] for r in runs),
            "p95_s": statistics.median(r["p95_s"] for r in runs),
            "cpu_per_fs": statistics.median(r["cpu_per_fs"] for r in runs),
            "measurements": sorted({r["measurements"] for r in runs}),
            "stages": {k: statistics.median(r["stages"][k] for r in runs) for k in runs[0]["stages"]}}


def compare(exes: dict[str, Path], repeats: int, work: Path, flights=FLIGHTS) -> dict:
    out = {}
    for scene, profile, seed in flights:
        flight = flight_path(scene, profile, seed)
        runs: dict[str, list[dict]] = {k: [] for k in exes}
        for i in range(repeats):
            for name, exe in exes.items():           # alternate, so drift hits both
                runs[name].append(run_once(exe, flight, work / f"{name}-{scene}-{profile}-{i}.db"))
        out[f"{scene}:{profile}:{seed}"] = {k: median_of(v) for k, v in runs.items()}
    return out


def print_table(results: dict, names: list[str]) -> None:
    head = (["flight"] + [f"{n} s/fs" for n in names] + [f"{n} p95 s" for n in names]
            + [f"{n} CPU s/fs" for n in names] + ["measurements"])
    if len(names) == 2:
        head.insert(3, "new/old")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for key, per in results.items():
        row = [key] + [f"{per[n]['s_per_fs']:.3f}" for n in names]
        if len(names) == 2:
            row.append(f"{per[names[1]]['s_per_fs'] / per[names[0]]['s_per_fs']:.2f}")
        row += [f"{per[n]['p95_s']:.3f}" for n in names]
        row += [f"{per[n]['cpu_per_fs']:.3f}" for n in names]
        row.append(" / ".join(",".join(map(str, per[n]["measurements"])) for n in names))
        print("| " + " | ".join(row) + " |")
    stages = list(next(iter(results.values()))[names[-1]]["stages"])
    print("\nstage medians, s (median over flights): " + ", ".join(
        f"{st} " + " / ".join(f"{statistics.median(per[n]['stages'].get(st, 0.0) for per in results.values()):.3f}"
                              for n in names) for st in stages))


def paced(exe: Path, work: Path, flights=FLIGHTS) -> dict:
    """Each flight replayed at its recorded rate (--paced): the upper pair at
    5 Hz for each key frame's two frame sets, 3 s of flight between key
    frames. Dropped frame sets and the processing time per flight."""
    out = {}
    for scene, profile, seed in flights:
        r = run_once(exe, flight_path(scene, profile, seed), work / f"paced-{scene}-{profile}.db", "--paced")
        out[f"{scene}:{profile}:{seed}"] = {"dropped": r["dropped"], "p95_s": r["p95_s"]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", metavar="REV", help="git revision to compare against")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--paced", action="store_true", help="also a paced 5 Hz replay (drops)")
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--flights", nargs="+", metavar="SCENE:PROFILE:SEED",
                    help="a subset (default: the six of the target)")
    args = ap.parse_args(argv)
    flights = FLIGHTS
    if args.flights:
        try:
            flights = [(sc, pr, int(sd)) for sc, pr, sd in (f.split(":") for f in args.flights)]
        except ValueError:
            ap.error("--flights takes SCENE:PROFILE:SEED, e.g. farmland:survey:1")
    here = Path(sys.executable).with_name("clearance")
    with tempfile.TemporaryDirectory(prefix="realtime-") as tmp:
        work = Path(tmp)
        exes = {}
        try:
            if args.baseline:
                exes["old"] = baseline_exe(args.baseline, work / "baseline")
            exes["new"] = here
            t0 = time.perf_counter()
            results = compare(exes, args.repeats, work, flights)
            print(f"# {len(flights)} flights x {args.repeats} runs per version, {time.perf_counter() - t0:.0f} s; "
                  f"{os.cpu_count()} CPUs; target <= {TARGET_S} s per frame set, p95 <= {TARGET_P95_S} s")
            print_table(results, list(exes))
            if args.paced:
                p = paced(here, work, flights)
                results["paced"] = p
                print("\npaced at the recorded rate (12 frame sets each): " + ", ".join(
                    f"{k} {v['dropped']} dropped (p95 {v['p95_s']:.3f} s)" for k, v in p.items()))
        finally:
            if args.baseline:
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(work / "baseline" / "tree")],
                               capture_output=True)
        if args.json_out:
            args.json_out.write_text(json.dumps(results, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
