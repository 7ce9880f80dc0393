"""`clearance onboard run`: a recorded flight through perception and the engine;
`clearance eval flight`: its findings against the flight's ground truth."""
from __future__ import annotations

import json
from dataclasses import asdict

import click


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


@command.command(name="run")
@click.option("--source", "source", required=True, type=click.Path(exists=True, file_okay=False),
              help="A recorded flight folder (recording-format v1).")
@click.option("--db", "db_path", required=True, type=click.Path(dir_okay=False), help="Findings store.")
@click.option("--corridor", "corridor_path", type=click.Path(exists=True, dir_okay=False),
              help="Corridor model (default: the flight's corridor.yaml).")
@click.option("--standard", help="Rule standard when the corridor names none.")
@click.option("--voltage", "voltage_kv", type=float, help="Voltage class (kV) when the corridor names none.")
@click.option("--rule-profile", help="Rule profile when the corridor names none.")
@click.option("--line-pairs", default="0,1", show_default=True,
              help="Pairs searched for conductors: 0 upper, 1 lower.")
@click.option("--confirm-frames", type=click.IntRange(1), default=2, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print the run summary as JSON.")
def run(source, db_path, corridor_path, standard, voltage_kv, rule_profile, line_pairs,
        confirm_frames, as_json):
    """Run every frame set of a recorded flight: perceive, judge, track, store."""
    from ..onboard.pipeline import PipelineConfig
    from ..onboard.run import run_flight

    config = PipelineConfig(line_pairs=_pairs(line_pairs))

    def progress(ts, result, perceived):
        if not as_json:
            c = result.judgement.counts()
            click.echo(f"frame {ts}: {len(result.judgement)} points, lines {perceived.lines_seen}, "
                       + ", ".join(f"{k} {v}" for k, v in c.items()), err=True)

    summary = run_flight(source, db_path, corridor_path=corridor_path, standard=standard,
                         voltage_kv=voltage_kv, rule_profile=rule_profile, config=config,
                         confirm_frames=confirm_frames, progress=progress)
    if as_json:
        click.echo(json.dumps(asdict(summary), indent=2))
        return
    click.echo(f"rules      {summary.rules_id}")
    click.echo(f"frame sets {summary.frame_sets_read} read, {summary.judged} judged, degraded "
               + (", ".join(f"{k} {v}" for k, v in summary.degraded.items()) or "0"))
    click.echo("status     " + ", ".join(f"{k} {v}" for k, v in summary.status_counts.items()))
    click.echo(f"violations {summary.violations_confirmed} confirmed, {summary.violations_suspected} suspected")
    t = summary.total_latency_s
    click.echo(f"latency    median {t['median']:.3f} s, p95 {t['p95']:.3f} s per frame set")
    for stage, v in summary.stage_latency_s.items():
        click.echo(f"  {stage:<15} median {v['median']:.3f} s, p95 {v['p95']:.3f} s")
    click.echo(f"findings   {summary.db_path}")


@click.command(name="flight")
@click.argument("flight", type=click.Path(exists=True, file_okay=False))
@click.option("--db", "db_path", required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def eval_flight(flight, db_path, as_json):
    """A run's findings against a synthetic flight's groundtruth/."""
    from ..corridor import load_corridor
    from ..evaluation import evaluate_flight, format_evaluation
    from ..onboard.run import resolve_rules
    from ..store import FindingsStore
    from pathlib import Path

    with FindingsStore(db_path, create=False) as store:
        corridor = load_corridor(Path(flight) / "corridor.yaml")
        ev = evaluate_flight(flight, store, resolve_rules(corridor))
    click.echo(json.dumps(ev.as_dict(), indent=2) if as_json else format_evaluation(ev))
