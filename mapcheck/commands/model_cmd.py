"""Model commands: `mapcheck dataset`, `train` and `explain`; torch is imported only when one runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click


@click.command("train")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option(
    "--out", "out_ckpt", required=True, type=click.Path(), help="Checkpoint name (writes .safetensors + .json)."
)
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="TOML file with a [train] table.")
@click.option("--epochs", type=int, help="Train up to this epoch (continues a resumable run).")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), help="Default cpu.")
@click.option("--model", "model_name", help="Model config: tiny, small, default, wide.")
@click.option("--heads", help="S, S+D, S+E or S+E+D (the paper's ablation).")
@click.option("--batch-size", type=int)
@click.option("--threads", type=int, help="Torch CPU threads.")
@click.option("--seed", type=int)
@click.option("--init", "init_from", type=click.Path(dir_okay=False),
              help="Start from this checkpoint's weights (fine-tune, e.g. the default on your fleet's logs).")
@click.option("--fresh", is_flag=True, help="Ignore an existing resume file and start from scratch.")
@click.option("--json", "as_json", is_flag=True, help="Print the final metrics as JSON.")
@click.option("--quiet", is_flag=True, help="No per-epoch lines.")
def train_cmd(
    dataset: str,
    out_ckpt: str,
    config_path: str | None,
    epochs: int | None,
    device: str | None,
    model_name: str | None,
    heads: str | None,
    batch_size: int | None,
    threads: int | None,
    seed: int | None,
    init_from: str | None,
    fresh: bool,
    as_json: bool,
    quiet: bool,
) -> None:
    """Train the stop-line network on a dataset folder built by `mapcheck dataset`."""
    from mapcheck.model.train import TrainConfig, train

    cfg = TrainConfig.load(
        config_path,
        epochs=epochs,
        device=device,
        model=model_name,
        heads=heads,
        batch_size=batch_size,
        threads=threads,
        seed=seed,
        init_from=init_from,
    )
    log = None if quiet else (lambda msg: click.echo(msg, err=as_json))
    metrics = train(dataset, out_ckpt, cfg, resume=not fresh, log=log)
    if as_json:
        click.echo(json.dumps(metrics, indent=2, sort_keys=True))
    elif not quiet:
        f1 = metrics.get("val_f1")
        best = f"best epoch {metrics['best_epoch']}" + (f", val pixel F1 {f1:.3f}" if f1 is not None else "")
        click.echo(f"wrote {out_ckpt} ({best})", file=sys.stdout)


@click.command("dataset")
@click.argument("logs", nargs=-1, required=True, type=click.Path(exists=True))
@click.option(
    "--map", "map_path", required=True, type=click.Path(exists=True, dir_okay=False), help="The logs' HD map."
)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Dataset folder to write.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="A TOML config to overlay.")
@click.option("--every-n", type=int, default=5, show_default=True, help="One sample every n fused lidar sweeps.")
@click.option("--town", help="Town name for the split (default: the map's folder or file name).")
@click.option("--float16", "float16", is_flag=True, help="Store inputs as float16 instead of quantized uint8.")
@click.option("--implicit", is_flag=True, help="Also label implicit stop lines (lanelet ends without paint).")
@click.option("--append", is_flag=True, help="Add to an existing dataset folder (same channels and grid).")
@click.option("--quiet", is_flag=True)
def dataset_cmd(
    logs: tuple[str, ...],
    map_path: str,
    out_dir: str,
    config_path: str | None,
    every_n: int,
    town: str | None,
    float16: bool,
    implicit: bool,
    append: bool,
    quiet: bool,
) -> None:
    """Build a training dataset from LOG... and their HD map (the map is the label)."""
    from mapcheck.config import Config
    from mapcheck.model.build import build_dataset

    say = None if quiet else (lambda msg: click.echo(msg, err=True))
    man = build_dataset(
        list(logs),
        map_path,
        out_dir,
        config=Config.load(config_path),
        every_n=every_n,
        town=town,
        input_dtype="float16" if float16 else "uint8",
        include_implicit=implicit,
        append=append,
        progress=say,
    )
    if not quiet:
        s = man.summary()
        click.echo(
            f"wrote {out_dir}: {s['samples']} samples, towns {s['towns']}, stop-line pixels {s['fg_fraction']:.4%}"
        )


@click.command("explain")
@click.argument("logs", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--time", "time_s", type=float, required=True, help="Seconds after the log start.")
@click.option("--out", "out_png", required=True, type=click.Path(dir_okay=False), help="X.png")
@click.option("--model", "model_path", type=click.Path(), help="Checkpoint (default: the packaged one).")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="A TOML config to overlay.")
@click.option("--quiet", is_flag=True)
def explain_cmd(
    logs: tuple[str, ...], time_s: float, out_png: str, model_path: str | None, config_path: str | None, quiet: bool
) -> None:
    """Draw the network's low/middle/high attention maps beside the input channels and the prediction."""
    import numpy as np

    from mapcheck.config import Config
    from mapcheck.errors import InputError
    from mapcheck.grid.at_time import fuse_log_at
    from mapcheck.grid.fusion import Fuser
    from mapcheck.model.explain import explain, render_explanation
    from mapcheck.model.infer import Predictor

    if not out_png.lower().endswith(".png"):
        raise InputError(f"--out must end in .png, got {out_png!r}", hint="e.g. --out explain.png")
    if not np.isfinite(time_s) or time_s < 0:
        raise InputError(f"--time must be a non-negative number of seconds, got {time_s}")
    config = Config.load(config_path)
    from mapcheck.grid.spec import grid_spec_for

    predictor = Predictor(model_path, threads=int(config.get("model", "threads")), channels=None, spec=None)
    fuser = Fuser(grid_spec_for(config, predictor.spec), config=config)
    frame, _ = fuse_log_at(list(logs), time_s, config, fuser)
    maps = explain(predictor, frame.grid, channels=frame.channels)
    render_explanation(frame.grid, frame.channels, maps, out_png, title=f"{Path(logs[0]).name} t={time_s:g} s")
    if not quiet:
        click.echo(f"wrote {out_png}: max p(stop line) {float(maps['prediction'].max()):.2f}")


COMMANDS: list[click.Command] = [train_cmd, dataset_cmd, explain_cmd]
