"""`clearance onboard run`: a recorded flight or the closed-loop simulator through
perception and the engine;
`clearance eval flight`: its findings against the flight's ground truth."""
from __future__ import annotations

import json
import signal

import click

from .options import SectionedCommand, json_option, refuse_options, rule_table_options


@click.group(name="onboard")
def command():
    """What runs on the UAV's computer."""


def _pairs(value: str) -> tuple[int, ...]:
    try:
        pairs = tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"'{value}': give pair indices like 0,1") from None
    if not pairs or any(p not in (0, 1) for p in pairs):
        raise click.BadParameter(f"'{value}': pairs are 0 (upper) and 1 (lower)")
    return pairs


SIM = "sim"
EXIT_INTERRUPTED = 130        # 128 + SIGINT, the shell's convention for Ctrl-C


RECORDED = ("corridor_path", "standard", "voltage_kv", "rule_profile", "paced", "speed", "loops", "queue_size")
SIMULATED = ("scene", "seed", "profile", "keyframes", "scale", "dt_s", "backward", "link_name", "guidance_name",
             "min_line_width_px")


@command.command(name="run", cls=SectionedCommand,
                 sections={"Recorded flight (--source FLIGHT)": RECORDED,
                           "Closed-loop simulator (--source sim)": SIMULATED})
@click.option("--source", "source", required=True, metavar="FLIGHT|sim",
              help="A recorded flight folder (recording-format v1), or 'sim' for the closed-loop simulator.")
@click.option("--db", "db_path", required=True, type=click.Path(dir_okay=False), help="Findings store.")
@click.option("--line-pairs", default="0,1", show_default=True,
              help="Pairs searched for conductors: 0 upper, 1 lower.")
@click.option("--confirm-frames", type=click.IntRange(1), default=2, show_default=True)
@json_option("Print the run summary as JSON (no status line).")
@click.option("-q", "--quiet", is_flag=True, help="No live status line.")
# a recorded flight
@click.option("--corridor", "corridor_path", type=click.Path(exists=True, dir_okay=False),
              help="Corridor model (default: the flight's corridor.yaml).")
@rule_table_options()
@click.option("--paced", is_flag=True,
              help="Replay at the recorded rate; stale frame sets are dropped when processing falls behind.")
@click.option("--speed", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="Pacing speed-up of --paced.")
@click.option("--loops", type=click.IntRange(1), default=1, show_default=True,
              help="Replay the flight this many times, re-stamped (long runs from a short flight).")
@click.option("--queue-size", type=click.IntRange(1), default=4, show_default=True,
              help="Frame sets waiting between the source and processing.")
# the simulator
@click.option("--scene", default="farmland", show_default=True, help="The synthetic scene.")
@click.option("--seed", type=int, default=0, show_default=True, help="The scene's seed.")
@click.option("--profile", type=click.Choice(["survey", "published"]), default="survey", show_default=True,
              help="Rig and flight profile (survey: the profile `clearance plan` computes for the rig).")
@click.option("--keyframes", type=click.IntRange(1), default=10, show_default=True,
              help="Key frames (frame sets) to fly.")
@click.option("--scale", type=click.FloatRange(0.05, 1.0), default=1.0, show_default=True,
              help="Image scale of the rendered cameras.")
@click.option("--step-time", "dt_s", type=click.FloatRange(min=0, min_open=True), default=5.0,
              show_default=True, help="Flight time between key frames, s.")
@click.option("--backward", is_flag=True, help="Fly the span from its to tower towards its from tower.")
@click.option("--link", "link_name", default=None, help="Flight link backend (default: log).")
@click.option("--guidance", "guidance_name", default=None, help="Guidance backend (default: geometric).")
@click.option("--min-line-px", "min_line_width_px", type=click.FloatRange(min=0), default=3.5, show_default=True,
              help="Survey profile: keep the conductors at least this wide in the lower images "
                   "(the detection range); 0: no range limit.")
@click.pass_context
def run(ctx, source, db_path, line_pairs, confirm_frames, as_json, quiet, **opts):
    """Perceive, judge, track and store every frame set of a source.

    A recorded flight is replayed as fast as possible (every frame set) or
    --paced; --source sim flies the closed loop: after each frame set the
    guidance computes the next target, the flight link gets it, the
    simulated UAV flies there. Options of the other kind of source are
    refused. A live status line goes to stderr (not with --json or
    --quiet). Ctrl-C finishes the frame set in progress, closes the store
    and exits with status 130; run again on the same store to resume
    (frame sets already stored are skipped).
    """
    from pathlib import Path

    from ..onboard.pipeline import PipelineConfig
    from ..onboard.run import (
        RunOptions,
        SimOptions,
        StatusLine,
        keep_heap_warm,
        run_flight,
        run_sim,
    )

    if source == SIM:
        refuse_options(ctx, RECORDED, "only for a recorded flight, not --source sim")
    else:
        refuse_options(ctx, SIMULATED, "only for --source sim, not a recorded flight")
        if not Path(source).is_dir():
            raise click.BadParameter(f"'{source}': not a flight folder (or 'sim')", param_hint="--source")
    keep_heap_warm()
    config = PipelineConfig(line_pairs=_pairs(line_pairs))
    status = None if (as_json or quiet) else StatusLine()
    options = RunOptions(config=config, confirm_frames=confirm_frames, status=status)
    if source == SIM:
        o = {k: opts[k] for k in SIMULATED}
        sim = SimOptions(scene=o["scene"], seed=o["seed"], profile=o["profile"], keyframes=o["keyframes"],
                         scale=o["scale"], dt_s=o["dt_s"], direction=-1.0 if o["backward"] else 1.0,
                         link_name=o["link_name"], guidance_name=o["guidance_name"],
                         min_line_width_px=o["min_line_width_px"] or None)
        summary = run_sim(db_path, sim, options=options)
    else:
        summary = run_flight(source, db_path, options=options, **{k: opts[k] for k in RECORDED})
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
    else:
        _print_summary(summary)
    if summary.interrupted:
        # 128 + the signal, as a shell reports it (SIGINT 130, SIGTERM 143)
        ctx.exit(128 + signal.SIGTERM if summary.stop_reason == "SIGTERM" else EXIT_INTERRUPTED)


def _print_summary(summary) -> None:
    click.echo(f"rules      {summary.rules_id}")
    click.echo(f"frame sets {summary.frame_sets_read} read, {summary.judged} judged, degraded "
               + (", ".join(f"{k} {v}" for k, v in summary.degraded.items()) or "0")
               + f", {summary.dropped} dropped, {summary.skipped_already_stored} already stored")
    click.echo("status     " + ", ".join(f"{k} {v}" for k, v in summary.status_counts.items()))
    click.echo(f"violations {summary.violations_confirmed} confirmed, {summary.violations_suspected} suspected")
    if summary.lines_seen_not_measured:
        click.echo("lines seen, not measured (frame sets): " + ", ".join(
            f"{why} {n}" for why, n in sorted(summary.lines_seen_not_measured.items())))
    t = summary.total_latency_s
    click.echo(f"latency    median {t['median']:.3f} s, p95 {t['p95']:.3f} s per frame set")
    for stage, v in summary.stage_latency_s.items():
        budget, over = summary.stage_budget_s.get(stage), summary.stage_over_budget.get(stage, 0)
        click.echo(f"  {stage:<15} median {v['median']:.3f} s, p95 {v['p95']:.3f} s"
                   + ("" if budget is None else f" (budget {budget:.3f} s, over in {over})"))
    if summary.guided:
        s, h = summary.standoff_m, summary.heading_error_deg
        click.echo(f"guidance   {summary.commands_sent} commands; "
                   + ", ".join(f"{k} {v}" for k, v in summary.guidance_status.items()))
        if summary.keepout_status:
            click.echo("keep-out   " + ", ".join(f"{k} {v}" for k, v in summary.keepout_status.items())
                       + " (design conductors)")
        if s:
            click.echo(f"standoff   median {s['median']:.2f} m (target {summary.standoff_target_m:g} m), "
                       f"min {s['min']:.2f} m, max {s['max']:.2f} m")
        if h:
            click.echo(f"heading    error |median| {h['abs_median']:.2f} deg, max {h['abs_max']:.2f} deg")
    if summary.interrupted:
        click.echo(f"stopped    {summary.stop_reason or 'interrupted'}: run again to resume")
    d = summary.design or {}
    if d.get("available"):
        click.echo(f"design     clearances at the rules' design condition, survey conductor "
                   f"{d['survey_temp_c']:.1f} degC ({d['how']})")
    elif d:
        click.echo(f"design     design_clearance_m null: {d.get('reason')}")
    ws = d.get("wind_swing")
    if ws and ws.get("reason"):
        click.echo(f"wind swing not judged: {ws['reason']}")
    elif ws:
        from clearance_engine.audit.store import FindingsStore

        with FindingsStore(summary.db_path, readonly=True) as store:
            a = store.analysis_summary()
        click.echo(f"wind swing {a['wind_swing']} findings at {ws['design_wind_ms']:g} m/s; side band seen along "
                   f"{a['wind_swing_observed_m']:.0f} m of {a['wind_swing_swung_m']:.0f} m of edge conductor "
                   "(elsewhere: not judged)")
    click.echo(f"findings   {summary.db_path}")
    for text in summary.warnings:
        click.echo(f"warning: {text}")


@click.command(name="flight")
@click.argument("flight", type=click.Path(exists=True, file_okay=False))
@click.option("--db", "db_path", required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def eval_flight(flight, db_path, as_json):
    """A run's findings against a synthetic flight's groundtruth/."""
    from pathlib import Path

    from ..audit.store import FindingsStore
    from ..evaluation.flights import evaluate_flight, format_evaluation
    from ..geo.corridor import load_corridor
    from ..onboard.run import resolve_rules

    with FindingsStore(db_path, create=False) as store:
        corridor = load_corridor(Path(flight) / "corridor.yaml")
        ev = evaluate_flight(flight, store, resolve_rules(corridor))
    click.echo(json.dumps(ev.as_dict(), indent=2) if as_json else format_evaluation(ev))
