"""The onboard runner's mechanics: bounded queue and stale-frame drops, the
status line, the --json summary, Ctrl-C, and resuming after SIGKILL.

Perception accuracy is tested elsewhere; here a stand-in for the perception
chain (points on the design conductors, no ground) keeps every frame set
cheap and deterministic, patched in-process or, for the subprocess tests, by
a small wrapper script around the CLI.
"""
from __future__ import annotations

import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clearance_engine import backends as bk
from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.cli.onboard import _print_summary
from clearance_engine.onboard.pipeline import STAGES, Perceived
from clearance_engine.onboard.run import _END, FrameQueue, RunOptions, StatusLine, run_flight
from clearance_engine.onboard.sources import RecordedFlightSource

REPO = Path(__file__).resolve().parents[2]
FLIGHT = REPO / "fixtures" / "flights" / "farmland-survey-s0"     # 4 frame sets, scale 0.2
N_FLIGHT = 4
POINTS = 20          # the stand-in's points per frame set (10 on each of two conductors)

# The perception chain replaced by a stand-in (its accuracy is not what is
# tested here, and its internals are not this file's business): points on two
# design conductors beside the UAV. STUB_DELAY_S slows every frame set down.
STUBS = r'''
import os, time
import numpy as np
from clearance_engine.errors import ClearanceError
from clearance_engine.onboard.pipeline import STAGES, Perceived

DELAY_S = float(os.environ.get("STUB_DELAY_S", "0"))


class StubPipeline:
    """Pipeline(rig, corridor, config, registry) stand-in: 10 points on each of
    the first two design conductors of the span beside the UAV, no ground."""

    def __init__(self, rig, corridor, config=None, registry=None):
        self.corridor = corridor

    def perceive(self, fs):
        if fs.degraded:
            raise ClearanceError(fs.degraded)
        time.sleep(DELAY_S)
        c, p = self.corridor, fs.upper_pose
        uav = c.to_world(p.lon_deg, p.lat_deg, p.alt_m)[0]
        where = c.locate(uav[None])
        conds = [m for m in c.conductors if m.span_id == where.span_id[0]][:2]
        s = where.chainage_m[0] + np.linspace(-4.5, 4.5, 10)
        pts = np.vstack([m.points_world(np.clip(s, 0.0, m.span_length_m)) for m in conds])
        ids = np.array([m.id for m in conds for _ in s], dtype=object)
        n = len(pts)
        return Perceived(int(fs.frame_ts_ns), pts, ids, np.empty((0, 3)), np.empty(0, np.int64),
                         np.zeros(n), np.zeros(n, bool), uav, {st: 0.001 for st in STAGES}, len(conds))
'''

WRAPPER = STUBS + r'''

if __name__ == "__main__":
    import sys
    import clearance_engine.onboard.run as runner
    runner.Pipeline = StubPipeline
    from clearance_engine.cli import main
    sys.exit(main())
'''


@pytest.fixture
def stubs(monkeypatch):
    """The perception stand-in in this process."""
    import clearance_engine.onboard.run as runner
    monkeypatch.setenv("STUB_DELAY_S", "0")
    ns: dict = {}
    exec(compile(STUBS, "stubs", "exec"), ns)
    monkeypatch.setattr(runner, "Pipeline", ns["StubPipeline"])


class SlowPerception:
    """Stands in for the perception chain: ``delay_s`` per frame set, no points."""

    def __init__(self, delay_s):
        self.delay_s, self.seen = delay_s, []

    def perceive(self, fs):
        time.sleep(self.delay_s)
        self.seen.append(int(fs.frame_ts_ns))
        return Perceived(int(fs.frame_ts_ns), np.empty((0, 3)), np.empty(0, object), np.empty((0, 3)),
                         np.empty(0, np.int64), np.zeros(0), np.zeros(0, bool), np.zeros(3),
                         {s: 0.001 for s in STAGES}, 0)


def _accounted(s) -> int:
    return s.judged + sum(s.degraded.values()) + s.dropped + s.skipped_already_stored + s.unprocessed


# ------------------------------------------------------------------ queue

def test_queue_drops_oldest_when_full():
    q = FrameQueue(2, drop_oldest=True)
    for i in range(5):
        assert q.put(i)
    assert q.dropped == 3 and q.max_seen == 2
    q.finish()
    assert [q.get(0.01), q.get(0.01), q.get(0.01)] == [3, 4, _END]


def test_queue_blocks_without_dropping():
    q = FrameQueue(1, drop_oldest=False)
    got = []

    def consume():
        while (item := q.get(0.05)) is not _END:
            if item is not None:
                time.sleep(0.01)
                got.append(item)

    t = threading.Thread(target=consume)
    t.start()
    for i in range(20):
        q.put(i)
    q.finish()
    t.join(5)
    assert got == list(range(20)) and q.dropped == 0 and q.max_seen == 1
    assert q.close() == 0 and q.put(99) is False       # closed: the reader stops


# ------------------------------------------------------------------ drops

def test_unpaced_replay_processes_every_frame_set(tmp_path):
    p = SlowPerception(0.02)
    s = run_flight(FLIGHT, tmp_path / "f.db", loops=3, queue_size=1, pipeline=p)
    assert s.frame_sets_read == s.judged == 3 * N_FLIGHT and s.dropped == 0
    assert len(set(p.seen)) == 3 * N_FLIGHT and p.seen == sorted(p.seen)
    # the process's CPU over the run: some, and never more than its cores could give in its wall time
    assert 0 < s.cpu_s <= (os.cpu_count() or 1) * s.wall_s + 0.5 and s.to_dict()["cpu_s"] == s.cpu_s


def test_frame_set_n_plus_1_is_perceived_while_n_is_judged_and_the_store_is_the_same(tmp_path):
    """Issue 22: perception runs one frame set ahead of the judge and the
    commit (the store stays on the main thread). The judge of frame set N
    waits until frame set N+1's perception has started: without the
    perception thread it never would. A single-threaded run stores the same."""
    import dataclasses

    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.pipeline import PipelineConfig

    corridor = load_corridor(FLIGHT / "corridor.yaml")
    threads, started = [], {}

    class Ahead(RingPerception):
        def perceive(self, fs):
            threads.append(threading.current_thread().name)
            started.setdefault(int(fs.frame_ts_ns), threading.Event()).set()
            return super().perceive(fs)

    waited = []
    order = sorted(int(f.frame_ts_ns) for f in RecordedFlightSource(FLIGHT))

    def judged(ts, result, perceived):
        nxt = order.index(int(ts)) + 1
        if nxt < len(order):
            ev = started.setdefault(order[nxt], threading.Event())
            waited.append(ev.wait(timeout=10.0))

    s = run_flight(FLIGHT, tmp_path / "a.db", pipeline=Ahead(corridor), options=RunOptions(progress=judged))
    assert s.judged == N_FLIGHT and waited == [True] * (N_FLIGHT - 1)
    assert set(threads) == {"perception"}
    single = RunOptions(config=dataclasses.replace(PipelineConfig(), pair_threads=1))
    threads.clear()
    run_flight(FLIGHT, tmp_path / "b.db", pipeline=RingPerception(corridor), options=single)
    rows = []
    for db in ("a.db", "b.db"):
        with FindingsStore(tmp_path / db) as store:
            rows.append([(m["frame_ts"], m["clearance_m"], m["status"]) for m in store.measurements()])
    assert rows[0] == rows[1] and len(rows[0]) == N_FLIGHT


class RingPerception(SlowPerception):
    """One conductor point on a design conductor beside the UAV, 8 m above a
    ring of 12 ground points 0.65 m from it in plan, 0.1 m apart in height:
    outside the default 0.5 m support (only the fill reaches them, their
    mean), inside a 0.8 m one (their highest)."""

    def __init__(self, corridor):
        super().__init__(0.0)
        self.corridor = corridor

    def perceive(self, fs):
        self.seen.append(int(fs.frame_ts_ns))
        c, p = self.corridor, fs.upper_pose
        uav = c.to_world(p.lon_deg, p.lat_deg, p.alt_m)[0]
        where = c.locate(uav[None])
        cond = next(m for m in c.conductors if m.span_id == where.span_id[0])
        pt = cond.points_world(np.clip(where.chainage_m, 0.0, cond.span_length_m))
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        ring = np.column_stack([pt[0, 0] + 0.65 * np.cos(a), pt[0, 1] + 0.65 * np.sin(a),
                                pt[0, 2] - 8.0 + 0.1 * np.arange(12)])
        return Perceived(int(fs.frame_ts_ns), pt, np.array([cond.id], dtype=object), ring,
                         np.zeros(12, np.int64), np.zeros(1), np.zeros(1, bool), uav,
                         {st: 0.001 for st in STAGES}, 1)


def test_a_run_limits_blas_and_opencv_threads_as_configured_and_restores_them(tmp_path):
    """Issue 22: inside a run each BLAS call gets one thread by default (its
    idle workers spun beside the chain's own threads) and OpenCV keeps its
    own; opencv_threads limits OpenCV too; after a run the previous limits
    are back; 0 leaves a library as it was."""
    import dataclasses

    import cv2
    from threadpoolctl import threadpool_info

    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.pipeline import PipelineConfig

    seen = []

    def blas():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    class Probe(RingPerception):
        def perceive(self, fs):
            seen.append((cv2.getNumThreads(), blas()))
            return super().perceive(fs)

    corridor = load_corridor(FLIGHT / "corridor.yaml")
    cv2.setNumThreads(2)
    before = blas()
    for i, (fields, inside) in enumerate((({}, (2, {1})), ({"opencv_threads": 1}, (1, {1})),
                                          ({"blas_threads": 0}, (2, before)))):
        seen.clear()
        options = RunOptions(config=dataclasses.replace(PipelineConfig(), **fields))
        run_flight(FLIGHT, tmp_path / f"{i}.db", pipeline=Probe(corridor), options=options)
        assert seen and all(s == inside for s in seen), fields
        assert cv2.getNumThreads() == 2 and blas() == before


def test_the_judge_params_given_are_used_and_recorded(tmp_path):
    import dataclasses

    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.judging.judge import JudgeParams
    corridor = load_corridor(FLIGHT / "corridor.yaml")
    params = JudgeParams(support_radius_m=0.8, fill_radius_m=2.0, hidden_edge_m=2.5)
    clearances = {}
    for name, given in (("default", JudgeParams()), ("given", params)):
        db = tmp_path / f"{name}.db"
        run_flight(FLIGHT, db, pipeline=RingPerception(corridor), options=RunOptions(judge_params=given))
        with FindingsStore(db, create=False) as st:
            recorded = st.manifest(st.runs()[0]["id"]).extra["judge_params"]
            clearances[name] = [m["clearance_m"] for m in st.measurements(None)]
        assert recorded == dataclasses.asdict(given)
    assert len(clearances["given"]) == N_FLIGHT
    # direct support within 0.8 m: the ring's highest, 8 - 1.1 m below the conductor
    assert clearances["given"] == pytest.approx([6.9] * N_FLIGHT, abs=1e-6)
    # the default 0.5 m reaches the ring only through the fill: its mean, 8 - 0.55 m
    assert clearances["default"] == pytest.approx([7.45] * N_FLIGHT, abs=1e-6)


class FlakyPerception(SlowPerception):
    """A backend that raises a non-ClearanceError on every third frame set."""

    def perceive(self, fs):
        if len(self.seen) % 3 == 1:
            self.seen.append(int(fs.frame_ts_ns))
            raise RuntimeError("remap: map too large\nsecond line")
        return super().perceive(fs)


def test_a_backend_failing_on_one_frame_set_degrades_it_and_the_run_goes_on(tmp_path):
    p = FlakyPerception(0.0)
    s = run_flight(FLIGHT, tmp_path / "f.db", loops=2, pipeline=p)
    failed = sum(1 for i in range(len(p.seen)) if i % 3 == 1)
    assert failed >= 1 and s.degraded == {"perception": failed} and s.judged == 2 * N_FLIGHT - failed
    assert s.stop_reason is None or "error" not in str(s.stop_reason)
    with FindingsStore(tmp_path / "f.db", create=False) as st:
        reasons = [f["degraded_reason"] for f in st.frames(st.runs()[0]["id"]) if f["degraded_reason"]]
    assert reasons == ["perception: backend error RuntimeError: remap: map too large"] * failed


def test_paced_replay_drops_stale_frame_sets_oldest_first(tmp_path):
    # the recording at 20x: frame sets 10 ms apart within a hover; 0.15 s each to process
    p = SlowPerception(0.15)
    s = run_flight(FLIGHT, tmp_path / "f.db", loops=5, paced=True, speed=20.0, queue_size=1, pipeline=p)
    assert s.frame_sets_read == 5 * N_FLIGHT
    assert s.dropped > 0 and s.judged < s.frame_sets_read
    assert _accounted(s) == s.frame_sets_read
    assert p.seen == sorted(p.seen)                   # still in time order, only older ones skipped
    with FindingsStore(tmp_path / "f.db", create=False) as st:
        assert len(st.frames(st.runs()[0]["id"])) == s.judged
    # the newest frame set is never the one dropped: the flight's last one is judged
    last = max(int(fs.frame_ts_ns) for fs in RecordedFlightSource(FLIGHT, loops=5))
    assert p.seen[-1] == last
    # latency stays bounded by the queue (one frame set waiting), it does not pile up
    assert s.latency_s["p95"] < 1.5


# ------------------------------------------------------------------ status line, summary

def test_status_line_reports_rate_latency_lines_and_violations(tmp_path):
    out = io.StringIO()
    s = run_flight(FLIGHT, tmp_path / "f.db", pipeline=SlowPerception(0.0),
                   options=RunOptions(status=StatusLine(out, interval_s=0)))
    lines = out.getvalue().splitlines()
    assert len(lines) == N_FLIGHT                       # one per frame set, no duplicate final line
    last = lines[-1]
    for word in (f"{N_FLIGHT} read", f"{N_FLIGHT} judged", "0 dropped", "fps", "latency", "lines 0",
                 "violations 0 suspected, 0 confirmed"):
        assert word in last, (word, last)
    assert s.judged == N_FLIGHT


def test_cli_json_summary(tmp_path, stubs):
    db = tmp_path / "f.db"
    res = CliRunner().invoke(main, ["onboard", "run", "--source", str(FLIGHT), "--db", str(db), "--json"])
    assert res.exit_code == 0, res.output
    assert "fps" not in res.stderr                       # no status line with --json
    d = json.loads(res.stdout)
    assert d["frame_sets_read"] == N_FLIGHT and d["judged"] == N_FLIGHT
    assert d["degraded"] == {} and d["dropped"] == 0 and d["interrupted"] is False
    assert set(d["stage_latency_s"]) == set(STAGES)
    for v in d["stage_latency_s"].values():
        assert 0 <= v["median"] <= v["p95"]
    assert d["measurements"] == POINTS * N_FLIGHT         # the stub line, judged every frame set
    assert "violations_suspected" in d and "violations_confirmed" in d and d["guided"] is False
    # the default output: a status line on stderr, the summary on stdout
    res = CliRunner().invoke(main, ["onboard", "run", "--source", str(FLIGHT), "--db", str(tmp_path / "g.db")])
    assert res.exit_code == 0 and "fps" in res.stderr and "frame sets 4 read" in res.stdout
    res = CliRunner().invoke(main, ["onboard", "run", "--source", str(FLIGHT), "--db", str(tmp_path / "h.db"), "-q"])
    assert res.exit_code == 0 and "fps" not in res.stderr
    res = CliRunner().invoke(main, ["onboard", "run", "--source", str(tmp_path / "nope"), "--db", str(db)])
    assert res.exit_code == 2 and "not a flight folder" in res.output


# ------------------------------------------------------------------ signals (subprocess)

def _start(tmp_path, db, loops, delay_s, *extra):
    script = tmp_path / "run_with_stubs.py"
    script.write_text(WRAPPER, encoding="utf-8")
    env = dict(os.environ, STUB_DELAY_S=str(delay_s), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, str(script), "onboard", "run", "--source", str(FLIGHT), "--db", str(db),
           "--loops", str(loops), "--json", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)


def _frames_ro(db) -> list[tuple]:
    """(frame_ts, id, n_points, written_at, measurements) per stored frame, read-only."""
    if not Path(db).is_file():
        return []
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return conn.execute(
                "SELECT f.frame_ts, f.id, f.n_points, f.written_at, "
                "(SELECT count(*) FROM measurements m WHERE m.frame_id = f.id) "
                "FROM frames f ORDER BY f.frame_ts").fetchall()
        finally:
            conn.close()
    except sqlite3.Error:          # not created yet
        return []


def _wait_frames(proc, db, n, timeout_s=60.0) -> list[tuple]:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        rows = _frames_ro(db)
        if len(rows) >= n:
            return rows
        if proc.poll() is not None:
            pytest.fail(f"runner ended early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"fewer than {n} frames committed after {timeout_s} s")


def _check_store(db) -> None:
    conn = sqlite3.connect(str(db))
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        dup = conn.execute("SELECT frame_ts, count(*) FROM frames GROUP BY run_id, frame_ts "
                           "HAVING count(*) > 1").fetchall()
        assert dup == []
        orphans = conn.execute("SELECT count(*) FROM measurements WHERE frame_id NOT IN "
                               "(SELECT id FROM frames)").fetchone()[0]
        assert orphans == 0
        assert len(conn.execute("SELECT id FROM runs").fetchall()) == 1
    finally:
        conn.close()


def test_sigkill_then_sigint_then_resume(tmp_path):
    """Killed mid-flight (SIGKILL), restarted and stopped with Ctrl-C (SIGINT),
    restarted again: every frame set stored exactly once, nothing committed
    before a kill or a stop touched again, the store consistent throughout."""
    db = tmp_path / "f.db"
    loops = 4
    total = loops * N_FLIGHT
    # 1. SIGKILL once a few frame sets are committed
    proc = _start(tmp_path, db, loops, 0.25)
    try:
        _wait_frames(proc, db, 3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL
    killed = _frames_ro(db)                 # everything committed up to the kill
    assert 3 <= len(killed) < total
    _check_store(db)
    assert _run_end(db) == (None, None)     # a killed run never said it ended

    # 2. restart: it resumes; Ctrl-C once it has committed two more
    proc = _start(tmp_path, db, loops, 0.25)
    try:
        _wait_frames(proc, db, len(killed) + 2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "SIGINT: stopping after the current frame set" in err and "Traceback" not in err
    # closed cleanly: the last connection checkpointed and removed the WAL
    # (checked before any reader of ours opens the file again)
    assert not Path(f"{db}-wal").exists()
    d = json.loads(out)
    assert d["interrupted"] is True and d["stop_reason"] == "SIGINT"
    assert d["skipped_already_stored"] == len(killed)
    stopped = _frames_ro(db)
    # what the summary says was committed is what the store holds, nothing half-written
    assert len(killed) + d["judged"] + sum(d["degraded"].values()) == len(stopped) < total
    assert all(r[2] == r[4] == POINTS for r in stopped)
    _check_store(db)
    assert _run_end(db)[1].startswith("interrupted")

    # 3. restart: it finishes the flight
    proc = _start(tmp_path, db, loops, 0.0)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    d = json.loads(out)
    assert d["interrupted"] is False
    assert d["skipped_already_stored"] == len(stopped) and d["judged"] == total - len(stopped)
    after = _frames_ro(db)
    _check_store(db)
    # every frame set present once; those committed before the kill and the stop untouched
    assert len(after) == total == len({r[0] for r in after})
    kept = {r[0]: r for r in after}
    for r in stopped:
        assert kept[r[0]] == r
    assert all(r[2] == r[4] == POINTS for r in after)
    ended_at, reason = _run_end(db)
    assert reason == "completed" and ended_at is not None


def _run_end(db):
    import sqlite3

    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return tuple(conn.execute("SELECT ended_at, end_reason FROM runs ORDER BY id DESC").fetchone())
    finally:
        conn.close()


_FAULTS_SCRIPT = """
import resource, sys
import numpy as np
if sys.argv[1] == "warm":
    from clearance_engine.onboard.run import keep_heap_warm
    assert keep_heap_warm()
np.ones(5 << 20)                       # imports and first use settle
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    a = np.ones(5 << 20)               # 40 MB: above glibc's default mmap threshold cap (32 MB)
    del a
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_warm_heap_reuses_freed_frame_sized_arrays():
    """keep_heap_warm: a freed 40 MB array is reused without faulting its
    pages in again (by default glibc unmaps it and the next one faults)."""
    import subprocess

    def faults(mode):
        out = subprocess.run([sys.executable, "-c", _FAULTS_SCRIPT, mode], capture_output=True, text=True,
                             check=True)
        return int(out.stdout.split()[-1])

    plain, warm = faults("plain"), faults("warm")
    # plain: every array faulted in again (numpy asks for huge pages where
    # the kernel allows, so fewer faults than 4 KB pages; 5321 here)
    assert plain > 500
    assert warm <= plain // 10


class TimedPerception(SlowPerception):
    """Reports a line detection time that alternates over and under its budget."""

    def perceive(self, fs):
        p = super().perceive(fs)
        over = len(self.seen) % 2 == 1
        p.timings_s["line_detection"] = bk.STAGE_BUDGETS_S["line_detection"] * (3.0 if over else 0.5)
        return p


def test_summary_has_stage_budgets_and_counts_over(tmp_path):
    s = run_flight(FLIGHT, tmp_path / "f.db", pipeline=TimedPerception(0.0))
    assert s.stage_budget_s == bk.STAGE_BUDGETS_S
    assert s.stage_over_budget["line_detection"] == (N_FLIGHT + 1) // 2      # frame sets 1, 3, ...
    assert s.stage_over_budget["rectify"] == 0                                # 1 ms, under 10 ms
    d = s.to_dict()
    assert d["stage_budget_s"]["ground_3d"] == bk.STAGE_BUDGETS_S["ground_3d"]
    out = io.StringIO()
    with redirect_stdout(out):
        _print_summary(s)
    assert f"budget {bk.STAGE_BUDGETS_S['line_detection']:.3f} s, over in {(N_FLIGHT + 1) // 2}" in out.getvalue()


class UnmeasuredPerception(SlowPerception):
    """Sees a line in every frame set that never measures (no right-image line)."""

    def perceive(self, fs):
        import dataclasses

        return dataclasses.replace(super().perceive(fs), lines_not_measured=("no line in the right image",) * 2)


def test_summary_counts_frame_sets_with_a_line_seen_and_not_measured(tmp_path):
    s = run_flight(FLIGHT, tmp_path / "f.db", pipeline=UnmeasuredPerception(0.0))
    assert s.lines_seen_not_measured == {"no line in the right image": N_FLIGHT}     # once per frame set
    out = io.StringIO()
    with redirect_stdout(out):
        _print_summary(s)
    assert f"lines seen, not measured (frame sets): no line in the right image {N_FLIGHT}" in out.getvalue()



def test_the_runner_warms_the_pipeline_up_before_the_first_frame_set_and_it_keeps_no_state(tmp_path):
    """Issue 22: first calls pay for OpenCV's one-off set-up, so the runner
    has the pipeline run each stage once on blank images while the reader
    decodes the first frame set; that leaves the pipeline's state as it was."""
    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.judging.engine import encode_state
    from clearance_engine.onboard.pipeline import Pipeline
    from clearance_engine.onboard.run import build_registry

    corridor = load_corridor(FLIGHT / "corridor.yaml")
    events = []

    class Warmed(RingPerception):
        def warm_up(self):
            events.append("warm")

        def perceive(self, fs):
            events.append("perceive")
            return super().perceive(fs)

    run_flight(FLIGHT, tmp_path / "a.db", pipeline=Warmed(corridor))
    assert events == ["warm"] + ["perceive"] * N_FLIGHT
    source = RecordedFlightSource(FLIGHT)
    pipe = Pipeline(source.rig, corridor, registry=build_registry())
    try:
        calls = []
        detect = pipe.detector.detect
        pipe.detector.detect = lambda image, *a: calls.append(image.shape) or detect(image, *a)
        before = encode_state(pipe.state())
        pipe.warm_up()
        assert encode_state(pipe.state()) == before
        w, h = source.rig.cameras[2].resolution
        assert calls == [(h, w, 3)] * 2                  # both images of the ground pair
    finally:
        pipe.close()
