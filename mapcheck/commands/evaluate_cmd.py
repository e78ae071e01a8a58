"""``mapcheck evaluate``: Precision / Recall / F1 / MAE per range bin, in the paper's table layout."""

from __future__ import annotations

import json
from pathlib import Path

import click

from mapcheck.config import Config
from mapcheck.errors import InputError
from mapcheck.io import write_text_atomic
from mapcheck.validate.inputs import expand_logs


@click.command("evaluate")
@click.argument("logs", nargs=-1, required=True, metavar="LOG...")
@click.option(
    "--map",
    "maps",
    multiple=True,
    required=True,
    help="True map: once for all logs, or once per log in the same order.",
)
@click.option("--model", "model_path", type=click.Path(), default=None, help="Checkpoint (default: packaged).")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None, help="TOML config.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Write the JSON here.")
@click.option("--max-dist", "max_dist_m", type=float, default=None, help="Largest match distance in m (default 2).")
@click.option(
    "--store", is_flag=True, help="Store the one-to-one per-bin rates in the checkpoint (validate uses them)."
)
@click.option("--name", default="ours", show_default=True, help="Row name in the printed table.")
def evaluate_cmd(
    logs: tuple[str, ...],
    maps: tuple[str, ...],
    model_path: str | None,
    config_path: str | None,
    json_out: str | None,
    max_dist_m: float | None,
    store: bool,
    name: str,
) -> None:
    """Evaluate the model on logs whose map is true (simulated worlds, or a trusted map).

    Scores two protocols: painted lines (the headline: per-lane and stacked map lines merged into the line of
    paint they draw) and the paper's one-to-one (each map line alone; the JSON's top-level "bins", and what
    --store keeps). See docs/evaluation.md.
    """
    from mapcheck.evaluation.logs import EVAL_MAX_DIST_M, evaluate_logs, store_rates
    from mapcheck.hdmap import load_map
    from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint
    from mapcheck.model.infer import Predictor

    cfg = Config.load(config_path)
    inputs = expand_logs(logs)
    if len(maps) not in (1, len(inputs)):
        raise InputError(f"{len(maps)} --map for {len(inputs)} logs", hint="pass one --map, or one per log")
    loaded = {m: load_map(m, cfg) for m in dict.fromkeys(maps)}
    pairs = [(lg, loaded[maps[0] if len(maps) == 1 else maps[k]]) for k, lg in enumerate(inputs)]
    ckpt = default_checkpoint(model_path)
    predictor = Predictor(ckpt, threads=int(cfg.get("model", "threads")))
    from mapcheck.grid.spec import grid_spec_for

    grid_spec_for(cfg, predictor.spec)  # a config [grid] the checkpoint does not share is an error
    metrics, per_log = evaluate_logs(
        pairs, predictor, cfg, angle_thresh_deg=float(cfg.get("associate", "angle_thresh_deg")),
        max_dist_m=max_dist_m or EVAL_MAX_DIST_M,
    )
    doc = metrics.to_json(model=str(predictor.checkpoint.path), logs=per_log, max_dist_m=max_dist_m or EVAL_MAX_DIST_M)
    click.echo(metrics.format_table(name))
    from mapcheck.report.channels import echo_missing_channels

    echo_missing_channels(per_log, click.echo)  # "camera: none, markings and semantics empty; ..."
    if json_out:
        write_text_atomic(json_out, json.dumps(doc, indent=1) + "\n")
    if store:
        store_rates(checkpoint_paths(Path(predictor.checkpoint.path))[1], doc)
        click.echo(f"stored per-bin rates in {checkpoint_paths(Path(predictor.checkpoint.path))[1]}")


COMMANDS: list[click.Command] = [evaluate_cmd]
