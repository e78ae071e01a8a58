"""Lidar realism: the simulated lidar's paint contrast, intensity, dropout, density and noise beside real sweeps.

Usage: .venv/bin/python benchmarks/bench_lidar_realism.py [--lidar even-32 vlp32c] [--duration 10] [--seeds 1 2 3]
       [--size 300]

Per seed a world (`simulate_world(seed, grid, size)`) and per profile one drive through it (`simulate_drive`,
the same seed, that lidar profile), every sweep recorded as the simulator made it (true pose, material of each
return); the world's paint is the label (its raster per kind). Prints one table per profile: each figure's real
value (two stacked VLP-32C at a city intersection, map crosswalks and painted lane boundaries as labels: the issue
that asked for the calibrated model), the simulated min-max over the seeds, and whether it lands in the real
range; and the simulated seconds per CPU second of each drive (recording excluded).
Definitions (returns 2-50 m from the sensor, horizontally):
- paint AUC / ratio: intensity of road returns on paint of a kind against road returns > 0.2 m from any paint;
  ratio = median / median; AUC = P(paint brighter) (ties half). "area" labels the whole zebra crossing.
- bright off paint: share of road returns >= 4x the asphalt median that lie > 0.2 m from any paint.
- asphalt spread: 1.4826 MAD / median of asphalt intensity per 10 m range bin, median over bins. Integer
  intensities get a +-0.5 dither for medians, MADs and AUCs (a median of 7 would otherwise jump by 14 %).
- adjacent noise: std of (I1 - I2) / mean(I1, I2) / sqrt(2) over same-beam neighbouring columns on asphalt.
- dropout: road firings (the ray's plane intersection on asphalt) with no return; run = consecutive columns.
- ground / m^2: ground returns per sweep in the annulus / its area. Range noise: 1.4826 MAD of the second
  difference of range along a beam on asphalt / sqrt(6); tails: share beyond 4 robust std (Gaussian: 0.006 %).
- near-kerb 3-9 cm: ground returns within 0.3 m of a kerb step, share 3-9 cm above the road.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
from scipy import ndimage, stats

from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.lidar import Lidar, LidarResult
from mapcheck.sim.raster import rasterize
from mapcheck.sim.scene import Material, Scene
from mapcheck.sim.world import World, load_world

# Real figures (issue: two stacked VLP-32C, city intersection); (lo, hi) is the range a simulated figure must hit
REAL: dict[str, tuple[str, tuple[float, float] | None]] = {
    "ratio crosswalk": ("0.9-1.0", (0.9, 1.0)),
    "ratio crosswalk area": ("0.9-1.0", (0.9, 1.0)),
    "ratio lane line": ("0.9-2.0", (0.9, 2.0)),
    "ratio stop line": ("n/a", None),
    "AUC crosswalk": ("0.52-0.55", (0.52, 0.55)),
    "AUC crosswalk area": ("0.52-0.55", (0.52, 0.55)),
    "AUC lane line": ("0.52-0.75", (0.52, 0.75)),
    "AUC stop line": ("n/a", None),
    "bright off paint %": ("33-97", (33.0, 97.0)),
    "asphalt spread": ("0.30-0.49", (0.30, 0.49)),
    "adjacent noise": ("0.12-0.16", (0.12, 0.16)),
    "dropout %": ("4-12", (4.0, 12.0)),
    "dropout run (firings)": ("clusters", (1.5, math.inf)),
    "ground/m2 20-30 m": ("3.0 / 2 sensors", (0.75, 2.25)),  # one sensor: half, +-50 %
    "ground/m2 40-50 m": ("0.43 / 2 sensors", (0.11, 0.32)),
    "range noise 0-10 m cm": ("0.5", (0.3, 0.8)),
    "range noise 40-50 m cm": ("1.9", (1.3, 2.6)),
    "range tails >4 sd %": ("heavy", (0.5, math.inf)),
    "near-kerb 3-9 cm %": ("24", (15.0, 35.0)),
    "integer intensity": ("yes", (1.0, 1.0)),
    "ground z robust std 5-15 m cm": ("rough", (0.8, math.inf)),
    "vehicle pts < 10 cm %": ("~0", (0.0, 0.2)),
}
BINS_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0)
_GROUND = (int(Material.ASPHALT), int(Material.CONCRETE), int(Material.GRASS), int(Material.SOIL))


@dataclass
class Labels:
    """Label rasters on the drive's scene grid."""

    scene: Scene
    kinds: dict[str, np.ndarray]  # name -> bool raster
    area: np.ndarray  # whole zebra crossings (stripes and gaps), as a map's crosswalk polygon labels them
    near_paint: np.ndarray
    kerb_zone: np.ndarray


@dataclass
class Record:
    """What the recorder keeps of all sweeps of one drive."""

    cols: dict[str, list[np.ndarray]] = field(default_factory=dict)
    road_firings: int = 0
    missing: int = 0
    runs: int = 0
    ground_counts: list[tuple[int, int]] = field(default_factory=list)

    def add(self, **arrays: np.ndarray) -> None:
        for k, v in arrays.items():
            self.cols.setdefault(k, []).append(v)

    def get(self, key: str) -> np.ndarray:
        return np.concatenate(self.cols.get(key, [np.zeros(0)]))


def labels_for(world: World) -> Labels:
    """The drive's scene (the padded world at 0.1 m) and per-kind paint masks."""
    b = world.bounds_m
    bounds = (b[0] - 50.0, b[1] - 50.0, b[2] + 50.0, b[3] + 50.0)
    scene = rasterize(world, 0.1, bounds)
    groups = {"stop line": ("stop_line",), "lane line": ("solid", "dashed"), "crosswalk": ("zebra",)}
    kinds = {}
    for name, ks in groups.items():
        kinds[name] = rasterize(replace(world, paint=[p for p in world.paint if p.kind in ks]), 0.1, bounds).paint > 0
    area = [replace(p, dash_m=None) for p in world.paint if p.kind == "zebra"]
    area_raster = rasterize(replace(world, paint=area), 0.1, bounds).paint > 0
    near = ndimage.binary_dilation(scene.paint > 0, iterations=2)
    raised = np.asarray(scene.ground_z_m, np.float32) > 0.06
    kerb = ndimage.binary_dilation(raised, iterations=3) & ndimage.binary_dilation(~raised, iterations=3)
    return Labels(scene, kinds, area_raster, near, kerb)


def record_sweep(rec: Record, lab: Labels, lidar: Lidar, res: LidarResult, o: np.ndarray, rot: np.ndarray) -> None:
    """Per-point labels and per-firing facts of one sweep."""
    cfg, sc = lidar.config, lab.scene
    p = res.points_map
    rows, cols, inside = sc.cell_of(p[:, :2])
    flat = np.where(inside, rows * sc.material.shape[1] + cols, 0)
    r = np.hypot(p[:, 0] - o[0], p[:, 1] - o[1])
    mat = res.material
    ground = np.isin(mat, _GROUND) & inside
    road = (mat == int(Material.ASPHALT)) & inside
    kind = np.zeros(p.shape[0], np.int8)  # 0 off paint, 1.. a kind, -1 near paint
    kind[lab.near_paint.ravel()[flat]] = -1
    for k, name in enumerate(lab.kinds, 1):
        kind[lab.kinds[name].ravel()[flat] & (kind <= 0)] = k
    ps = res.sweep.points_sensor.astype(np.float64)
    n_az = cfg.n_azimuth
    col = np.rint(np.arctan2(ps[:, 1], ps[:, 0]) / (2 * math.pi / n_az)).astype(np.int64) % n_az
    ring = np.asarray(res.sweep.ring, np.int64)
    inten = res.sweep.intensity.astype(np.float64)
    rng3 = np.linalg.norm(ps, axis=1)
    in_kerb = lab.kerb_zone.ravel()[flat]
    ok = road & (kind == 0) & (r >= 2.0) & (r < 50.0) & ~in_kerb
    area = lab.area.ravel()[flat]
    kind[area & (kind <= 0)] = -2
    rec.add(r=r[road], inten=inten[road], kind=kind[road], area=area[road], z=p[road, 2],
            integer=np.rint(inten) == inten)
    rec.add(kerb_z=p[ground & in_kerb & (r < 50), 2])
    veh = mat == int(Material.VEHICLE)
    rec.add(veh_low=p[veh, 2] < 0.1)  # the towns' roads lie at z = 0
    # lattice of clean asphalt returns: adjacent-firing intensity noise, second differences of range
    lat_i = np.full((cfg.beams, n_az), np.nan)
    lat_r = np.full((cfg.beams, n_az), np.nan)
    lat_i[ring[ok], col[ok]], lat_r[ring[ok], col[ok]] = inten[ok], rng3[ok]
    a, b = lat_i[:, :-1], lat_i[:, 1:]
    pair = np.isfinite(a) & np.isfinite(b) & (a + b > 0)
    rec.add(adj=(a[pair] - b[pair]) / (0.5 * (a[pair] + b[pair])))
    d2 = lat_r[:, :-2] - 2 * lat_r[:, 1:-1] + lat_r[:, 2:]
    trip = np.isfinite(d2)
    rec.add(d2=d2[trip], d2_r=lat_r[:, 1:-1][trip])
    # firings: plane intersection of every ray on asphalt 2-50 m out, and whether it returned anything
    d = lidar.dirs_sensor @ rot.T
    z0 = float(np.asarray(sc.ground_z_m, np.float64)[sc.cell_of(o[None, :2])[0][0], sc.cell_of(o[None, :2])[1][0]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < -1e-4, (o[2] - z0) / -d[:, 2], np.inf)
    hx, hy = o[0] + t * d[:, 0], o[1] + t * d[:, 1]
    s = np.hypot(hx - o[0], hy - o[1])
    fin = np.isfinite(s) & (s >= 2.0) & (s < 50.0)
    fr, fc, fin_in = sc.cell_of(np.column_stack([np.where(fin, hx, 0.0), np.where(fin, hy, 0.0)]))
    fire = np.zeros(t.size, bool)
    fire[fin & fin_in] = sc.material[fr[fin & fin_in], fc[fin & fin_in]] == Material.ASPHALT
    fire = fire.reshape(cfg.beams, n_az)
    returned = np.zeros((cfg.beams, n_az), bool)
    returned[ring, col] = True
    miss = fire & ~returned
    rec.road_firings += int(fire.sum())
    rec.missing += int(miss.sum())
    rec.runs += int((miss & ~np.roll(miss, 1, axis=1)).sum())
    g = ground & (r >= 20) & (r < 30)
    rec.ground_counts.append((int(g.sum()), int((ground & (r >= 40) & (r < 50)).sum())))


def drive_record(world_dir: Path, lab: Labels, profile: str, seed: int, duration_s: float, out: Path
                 ) -> tuple[Record, float]:
    """Drive once with ``profile``, recording every sweep; returns the record and simulated s per CPU s."""
    rec = Record()
    cast = Lidar.cast

    def recording_cast(self: Lidar, scene: Scene, static: Any, map_T_sensor: Any, rng: np.random.Generator,
                       stamp_ns: int, dynamic_boxes: Any = None) -> LidarResult:
        res = cast(self, scene, static, map_T_sensor, rng, stamp_ns, dynamic_boxes)
        c0 = time.process_time()
        record_sweep(rec, lab, self, res, map_T_sensor.translation, map_T_sensor.rotation)
        skipped[0] += time.process_time() - c0
        return res

    skipped = [0.0]
    cfg = DriveConfig(duration_s=duration_s, seed=seed, lidar_profile=profile)
    c0 = time.process_time()
    with mock.patch.object(Lidar, "cast", recording_cast):
        simulate_drive(world_dir, out, cfg)
    cpu = time.process_time() - c0 - skipped[0]
    return rec, duration_s / cpu


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    if pos.size == 0 or neg.size == 0:
        return math.nan
    ranks = stats.rankdata(np.concatenate([pos, neg]))
    return float((ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2) / (pos.size * neg.size))


def robust_std(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else math.nan


def figures(rec: Record, kind_names: list[str]) -> dict[str, float]:
    """The table's figures for one drive."""
    r, inten, kind = rec.get("r"), rec.get("inten"), rec.get("kind")
    sel = (r >= 2.0) & (r < 50.0)
    r, inten, kind, area = r[sel], inten[sel], kind[sel], rec.get("area")[sel].astype(bool)
    if np.all(np.rint(inten) == inten):  # integer intensities: dither, or medians and MADs jump by whole steps
        inten = inten + np.random.default_rng(0).uniform(-0.5, 0.5, inten.size)
    neg = inten[kind == 0]
    med = float(np.median(neg))
    out: dict[str, float] = {}
    for k, name in enumerate([*kind_names, "crosswalk area"], 1):
        pos = inten[area] if name == "crosswalk area" else inten[kind == k]
        out[f"ratio {name}"] = float(np.median(pos)) / med if pos.size else math.nan
        out[f"AUC {name}"] = auc(pos, neg)
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:], strict=True):
        b = (r >= lo) & (r < hi)
        out[f"AUC paint {lo:.0f}-{hi:.0f} m"] = auc(inten[b & (kind > 0)], inten[b & (kind == 0)])
    bright = inten >= 4.0 * med
    out["bright off paint %"] = 100.0 * float(np.mean(kind[bright] == 0)) if bright.any() else math.nan
    spreads = []
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:], strict=True):
        x = inten[(kind == 0) & (r >= max(lo, 2.0)) & (r < hi)]
        if x.size > 50:
            spreads.append(robust_std(x) / max(float(np.median(x)), 1e-9))
    out["asphalt spread"] = float(np.median(spreads))
    adj = rec.get("adj")
    adj = adj[np.abs(adj) < 1.0]
    out["adjacent noise"] = float(np.std(adj)) / math.sqrt(2.0)
    out["dropout %"] = 100.0 * rec.missing / max(rec.road_firings, 1)
    out["dropout run (firings)"] = rec.missing / max(rec.runs, 1)
    g = np.array(rec.ground_counts, float)
    out["ground/m2 20-30 m"] = float(g[:, 0].mean()) / (math.pi * (30**2 - 20**2))
    out["ground/m2 40-50 m"] = float(g[:, 1].mean()) / (math.pi * (50**2 - 40**2))
    d2, d2r = rec.get("d2"), rec.get("d2_r")
    for lo, hi in ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 40.0), (40.0, 50.0)):
        x = d2[(d2r >= lo) & (d2r < hi)]
        out[f"range noise {lo:.0f}-{hi:.0f} m cm"] = 100.0 * robust_std(x) / math.sqrt(6.0)
    sd = robust_std(d2[d2r < 50])
    out["range tails >4 sd %"] = 100.0 * float(np.mean(np.abs(d2 - np.median(d2)) > 4 * sd))
    kz = rec.get("kerb_z")
    out["near-kerb 3-9 cm %"] = 100.0 * float(np.mean((kz > 0.03) & (kz < 0.09))) if kz.size else math.nan
    out["integer intensity"] = float(np.all(rec.get("integer")))
    z = rec.get("z")[sel]
    near = (kind == 0) & (r >= 5.0) & (r < 15.0)
    out["ground z robust std 5-15 m cm"] = 100.0 * robust_std(z[near])
    low = rec.get("veh_low")
    out["vehicle pts < 10 cm %"] = 100.0 * float(np.mean(low)) if low.size else math.nan
    return out


def table(profile: str, per_seed: list[dict[str, float]], speed: list[float]) -> str:
    """Markdown table: figure | real | simulated (min-max over seeds) | lands."""
    lines = [f"lidar profile {profile}: {len(per_seed)} drive(s), sim s per CPU s "
             f"{min(speed):.2f}-{max(speed):.2f}", "", "| figure | real | simulated | lands |", "|---|---|---|---|"]
    for key in per_seed[0]:
        vals = np.array([f[key] for f in per_seed])
        vals = vals[np.isfinite(vals)]
        real, rng = REAL.get(key, ("n/a", None))
        if vals.size == 0:
            lines.append(f"| {key} | {real} | none | |")
            continue
        lo, hi = float(vals.min()), float(vals.max())
        text = f"{lo:.2f}" if math.isclose(lo, hi, rel_tol=0.005, abs_tol=0.005) else f"{lo:.2f}-{hi:.2f}"
        lands = "" if rng is None else ("yes" if rng[0] <= lo and hi <= rng[1] else "no")
        lines.append(f"| {key} | {real} | {text} | {lands} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lidar", nargs="+", default=["even-32", "vlp32c"])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--size", type=float, default=300.0)
    args = ap.parse_args()
    from mapcheck.sim.synth import simulate_world

    per_seed: dict[str, list[dict[str, float]]] = {p: [] for p in args.lidar}
    speed: dict[str, list[float]] = {p: [] for p in args.lidar}
    print(f"grid worlds of {args.size:g} m and {args.duration:g} s drives, seeds {args.seeds}")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            world_dir = Path(tmp) / f"world{seed}"
            simulate_world(world_dir, seed=seed, style="grid", size_m=args.size)
            lab = labels_for(load_world(world_dir))
            for profile in args.lidar:
                rec, sim_per_cpu = drive_record(world_dir, lab, profile, seed, args.duration, Path(tmp) / "d.mcap")
                per_seed[profile].append(figures(rec, list(lab.kinds)))
                speed[profile].append(sim_per_cpu)
            del lab
    for profile in args.lidar:
        print()
        print(table(profile, per_seed[profile], speed[profile]))


if __name__ == "__main__":
    main()
