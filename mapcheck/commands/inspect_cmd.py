"""``mapcheck inspect LOG... [--json] [--config CFG]``: topics, types, counts, rates, duration, roles, issues."""

from __future__ import annotations

import json
from typing import Any

import click

from mapcheck.config import Config


def inspect_log(paths: list[str], config: Config) -> dict[str, Any]:
    """The facts ``mapcheck inspect`` prints, after running the replay's timing and pose checks."""
    from mapcheck.logs.replay import open_log

    with open_log(paths, config) as replay:
        checks = replay.check()
        out = replay.summary()
        out["checks"] = checks
        out["cameras"] = replay.camera_summary()
        return out


def _text(info: dict[str, Any]) -> str:
    lines = []
    for f in info["files"]:
        lines.append(f"file      {f['path']} ({f['format']}{', salvaged' if f['salvaged'] else ''})")
    lines.append(f"duration  {info['duration_s']:.3f} s")
    lines.append("topics")
    width = max((len(t) for t in info["topics"]), default=5)
    for topic, t in info["topics"].items():
        lines.append(f"  {topic:<{width}}  {t['type']:<45} {t['count']:>8}  {t['rate_hz']:8.2f} Hz")
    lines.append(f"roles (preset {info['roles']['preset']})")
    for role, c in info["roles"].items():
        if role == "preset":
            continue
        used = f"{c['topic']} [{c['type']}] ({c['how']})" if c["topic"] else f"- ({c['problem']})"
        lines.append(f"  {role:<10} {used}")
    lines.append(f"pose from {info['pose_source']}")
    if info.get("cameras"):
        lines.append("cameras")
        for c in info["cameras"]:
            lines.append(f"  {c['name']:<10} {c['image_topic']} {c['size']} {c['rate_hz']:.2f} Hz, calibration: "
                         f"{c['calibration']}" + (f", distortion {c['distortion']}" if c["distortion"] else ""))
    ch = info["checks"]
    if ch.get("frames") or ch.get("skipped"):
        lines.append(f"frames    {ch['frames']} usable, {ch['skipped']} skipped")
    if ch.get("poses", -1) >= 0 and not ch.get("frames"):
        lines.append(f"poses     {ch['poses']} usable pose samples")
    issues = info["issues"]
    lines.append(f"issues    {len(issues)}" + (f" ({json.dumps(info['issue_counts'])})" if issues else ""))
    for i in issues[:20]:
        lines.append(f"  [{i['severity']}] {i['kind']}: {i['message']}")
    if len(issues) > 20:
        lines.append(f"  ... {len(issues) - 20} more (use --json)")
    return "\n".join(lines)


@click.command("inspect")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="A TOML file to overlay.")
def inspect_cmd(logs: tuple[str, ...], as_json: bool, config_path: str | None) -> None:
    """List a log's topics, types, counts, rates, duration, the topics mapcheck will use and issues found.

    LOGS are one or more ROS 1 .bag, rosbag2 sqlite3 .db3 or .mcap files or rosbag2 folders (a split log).
    """
    info = inspect_log(list(logs), Config.load(config_path))
    click.echo(json.dumps(info, indent=2, sort_keys=False) if as_json else _text(info))


COMMANDS: list[click.Command] = [inspect_cmd]
