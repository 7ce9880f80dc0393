"""`clearance train detection|segmentation` (thin layer; torch and the plugins
are imported inside the commands, the core never imports them)."""
from __future__ import annotations

from pathlib import Path

import click

from ..errors import ClearanceError


def _common(f):
    opts = [
        click.option("--data", "data", multiple=True, type=click.Path(path_type=Path),
                     help="Training data folder (repeatable)."),
        click.option("--out", "out", required=True, type=click.Path(path_type=Path),
                     help="Weights file to write (.pt; a .json sidecar and a .pt.ckpt checkpoint go beside it)."),
        click.option("--device", default="cpu", show_default=True, help="torch device: cpu or cuda."),
        click.option("--epochs", default=30, show_default=True, help="Epochs (lr / 10 every --lr-step)."),
        click.option("--steps-per-epoch", default=50, show_default=True, help="Batches per epoch."),
        click.option("--batch", default=4, show_default=True),
        click.option("--lr", default=0.01, show_default=True,
                     help="Initial lr of the attention/decoder heads; the encoder trains at lr / 10."),
        click.option("--lr-step", default=10, show_default=True, help="Epochs between lr / 10 decays."),
        click.option("--width", default=0.25, show_default=True, help="Channel width multiplier (1 = published)."),
        click.option("--crop", "crop_px", default=256, show_default=True, help="Training crop size, px."),
        click.option("--seed", default=0, show_default=True),
        click.option("--threads", default=1, show_default=True, help="torch CPU threads."),
        click.option("--max-minutes", type=float, default=None,
                     help="Stop after the epoch that passes this wall time (resume later)."),
        click.option("--resume", is_flag=True, help="Continue from <out>.ckpt."),
        click.option("--init", "init", type=click.Path(path_type=Path, exists=True, dir_okay=False), default=None,
                     help="Start from this weights file (fine-tune; same architecture options)."),
        click.option("--held-out", "held_out", multiple=True,
                     help="What is kept out of training for measurement (recorded in the weights' metadata)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _run(task, data, out, device, threads, resume, init, extra_meta, data_fn, held_out=(), **cfg_kw):
    import torch

    from clearance_engine.plugins import train as tr

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ClearanceError(f"--device {device}: no CUDA device available")
    torch.set_num_threads(int(threads))
    cfg = tr.TrainConfig(task=task, device=device, **cfg_kw)
    samples = data_fn()
    info = tr.train(cfg, samples, out, resume=resume, init=init, meta=dict(extra_meta, held_out=list(held_out)))
    click.echo(f"wrote {out} ({Path(out).stat().st_size} bytes) after {info['epochs_done']} epochs, "
               f"last loss {info['loss_history'][-1] if info['loss_history'] else float('nan'):.4f}")


@click.group(name="train")
def command() -> None:
    """Train the learned perception backends (needs torch)."""


@command.command(name="detection")
@_common
@click.option("--pos-weight", default=1.0, show_default=True, help="BCE weight of line pixels (1 = plain BCE).")
@click.option("--refine-channels", default=0, show_default=True,
              help="Channels of the refinement modules (0: 64 x width).")
@click.option("--head-stride", type=click.Choice(["2", "4"]), default="2", show_default=True,
              help="Resolution of the maps and refinement: 1/2 (published-like) or 1/4 (compact, CPU).")
def train_detection(data, out, device, epochs, steps_per_epoch, batch, lr, lr_step, width, crop_px, seed, threads,
                    max_minutes, resume, init, held_out, pos_weight, refine_channels, head_stride):
    """Train the power line network on PLD-UAV layout folders (images/ + masks/)."""
    if not data:
        raise ClearanceError("give at least one --data folder")

    def data_fn():
        from clearance_engine.plugins import train as tr
        return tr.detection_samples(data)

    meta = {"trained_on": [str(d) for d in data]}
    _run("detection", data, out, device, threads, resume, init, meta, data_fn, held_out, epochs=epochs,
         steps_per_epoch=steps_per_epoch, batch=batch, lr=lr, lr_step=lr_step, width=width, crop_px=crop_px,
         seed=seed, max_minutes=max_minutes, pos_weight=pos_weight, refine_channels=refine_channels,
         head_stride=int(head_stride))


@command.command(name="segmentation")
@_common
@click.option("--work-long-side", default=512, show_default=True,
              help="Images are resized to this long side (the segmenter's working size).")
@click.option("--synthetic-seeds", default="", help="World seeds of cached synthetic renders, e.g. 1,2,3,4.")
@click.option("--synthetic-cache", type=click.Path(path_type=Path), default=None,
              help="Folder caching the synthetic renders.")
@click.option("--class-weights", type=click.Choice(["none", "median"]), default="none", show_default=True,
              help="Cross-entropy class weights: none (plain CE) or median-frequency balancing.")
def train_segmentation(data, out, device, epochs, steps_per_epoch, batch, lr, lr_step, width, crop_px, seed,
                       threads, max_minutes, resume, init, held_out, work_long_side, synthetic_seeds, synthetic_cache,
                       class_weights):
    """Train the ground segmentation network (aerial-seg / flight / images+masks folders, synthetic renders)."""
    try:
        seeds = [int(s) for s in synthetic_seeds.split(",") if s.strip()]
    except ValueError:
        raise ClearanceError(f"--synthetic-seeds {synthetic_seeds!r}: expected comma-separated integers") from None

    def data_fn():
        from clearance_engine.plugins import train as tr
        return tr.segmentation_sources(data, work_long_side, synthetic_cache, seeds,
                                       log=lambda s: click.echo(s, err=True))

    meta = {"trained_on": [str(d) for d in data] + ([f"synthetic seeds {seeds} (cam2, all scenes, both profiles, "
                                                     f"7 key frames 12 m apart, half size)"] if seeds else [])}
    _run("segmentation", data, out, device, threads, resume, init, meta, data_fn, held_out, epochs=epochs,
         steps_per_epoch=steps_per_epoch, batch=batch, lr=lr, lr_step=lr_step, width=width, crop_px=crop_px,
         seed=seed, max_minutes=max_minutes, work_long_side=work_long_side, class_weights=class_weights)
