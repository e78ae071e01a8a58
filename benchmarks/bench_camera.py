"""Camera images: simulated render cost, mapcheck's cost per image, and how well the markings agree.

    .venv/bin/python benchmarks/bench_camera.py [--rig front|ring] [--seconds 20] [--world DIR] [--seed 5]
        [--render-images 30] [--keep LOG] [--cv-threads 1] [--render-only]

Single-threaded (BLAS threads = 1; OpenCV threads ``--cv-threads``, default 1). Steps: a town (``--world``, else
a 400 m grid town, seed 1) and a drive through it with camera images and the ready-made layers; the simulator's
render + JPEG encode per image at poses of that drive; per image in the replay: JPEG decode, the lidar ground (per
sweep), projection + detector (+ semantics); and the markings of two fusers of the same log, one from the
ready-made layers only and one from the images only, compared cell by cell with the world's paint (any paint
inside a 0.26 m cell) and with each other every 20 frames. Figures are printed, not asserted.
"""

from __future__ import annotations

import os
import sys

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from mapcheck.geo import SE2, SE3  # noqa: E402
from mapcheck.grid.camera_ground import SweepGround  # noqa: E402
from mapcheck.grid.camera_images import image_layers  # noqa: E402
from mapcheck.grid.fusion import Fuser, FusionParams  # noqa: E402
from mapcheck.logs import open_log  # noqa: E402
from mapcheck.logs.images import decode_image  # noqa: E402
from mapcheck.logs.issues import IssueLog  # noqa: E402
from mapcheck.logs.reader import merged_messages  # noqa: E402
from mapcheck.sim.camera_images import CameraRig, CameraRigConfig, scene_boxes_now  # noqa: E402
from mapcheck.sim.drive import DriveConfig, simulate_drive  # noqa: E402
from mapcheck.sim.raster import rasterize  # noqa: E402
from mapcheck.sim.world import World, load_world  # noqa: E402

cv2.setNumThreads(1)
K3 = np.ones((3, 3), np.uint8)


def _ms(xs: list[float]) -> str:
    xs = sorted(xs)
    return f"median {1e3 * statistics.median(xs):.1f} ms, p90 {1e3 * xs[int(0.9 * (len(xs) - 1))]:.1f} ms (n={len(xs)})"


def bench_render(world: World, trace: np.ndarray, rig_cfg: CameraRigConfig, n: int) -> None:
    """Render + encode at ``n`` poses of the drive (the scene window rasterized once around them)."""
    idx = np.linspace(0, len(trace) - 1, n).astype(int)
    xy = trace[idx, 1:3]
    lo, hi = xy.min(axis=0) - 120.0, xy.max(axis=0) + 120.0
    scene = rasterize(world, 0.1, (lo[0], lo[1], hi[0], hi[1]))
    rig = CameraRig(rig_cfg, 0)
    boxes = scene_boxes_now(scene, None)
    render, encode, size = [], [], []
    for i in idx:
        pose = SE3.from_se2(SE2(float(trace[i, 1]), float(trace[i, 2]), float(trace[i, 3])))
        t0 = time.perf_counter()
        imgs = rig.render(scene, pose, boxes, float(trace[i, 4]))
        t1 = time.perf_counter()
        for img in imgs:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, rig_cfg.jpeg_quality])
            size.append(len(buf))
        t2 = time.perf_counter()
        render.append((t1 - t0) / len(imgs))
        encode.append((t2 - t1) / len(imgs))
    both = [a + b for a, b in zip(render, encode, strict=True)]
    w, h = rig_cfg.cameras[0].width_px, rig_cfg.cameras[0].height_px
    print(f"sim render per {w}x{h} image: {_ms(render)}; JPEG encode: {_ms(encode)}; together: {_ms(both)}; "
          f"JPEG {statistics.median(size) / 1e3:.0f} KB median")


def bench_path(log: Path) -> None:
    """Decode, lidar ground and projection + detector per image of the log."""
    decode, ground_t, project, project_ms = [], [], [], []
    with open_log(log) as replay:
        topics = {c.image_topic for c in replay.roles.cameras}
        for _, _topic, msgtype, raw, src in merged_messages(replay.sources, topics, IssueLog()):
            msg = src.deserialize(raw, msgtype)
            t0 = time.perf_counter()
            decode_image(msg, msgtype)
            decode.append(time.perf_counter() - t0)
        for frame in replay.frames(prefetch=False):
            if not frame.images:
                continue
            t0 = time.perf_counter()
            ground = SweepGround.from_frame(frame)
            ground_t.append(time.perf_counter() - t0)
            for img in frame.images.values():
                t0 = time.perf_counter()
                image_layers(img, ground)
                project.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                image_layers(img, ground, semantics=False)
                project_ms.append(time.perf_counter() - t0)
    print(f"JPEG decode per image: {_ms(decode)}")
    print(f"lidar ground + obstacles per sweep: {_ms(ground_t)}")
    print(f"projection + marking detector + semantics per image: {_ms(project)}")
    print(f"projection + marking detector (no semantics) per image: {_ms(project_ms)}")
    total = statistics.median(decode) + statistics.median(project) + statistics.median(ground_t)
    print(f"camera path per image (decode + lidar ground + projection, detector, semantics): {1e3 * total:.1f} ms")


def _crop(f: Fuser, name: str) -> np.ndarray:
    assert f._pose is not None
    m = f.world.crop_matrix(f.spec, f._pose.to_se2())
    return np.asarray(f.world.crop(name, f.spec, m))


def _paint_truth(world: World, f: Fuser) -> np.ndarray:
    assert f._pose is not None
    xy = f._pose.to_se2().apply(f.spec.cell_centers_ego().reshape(-1, 2))
    lo, hi = xy.min(axis=0) - 2.0, xy.max(axis=0) + 2.0
    scene = rasterize(world, 0.1, (lo[0], lo[1], hi[0], hi[1]))
    paint = cv2.dilate(scene.paint, K3)  # a 0.26 m cell holds 0.1 m cells up to 1.5 away from its centre's
    r, c, ins = scene.cell_of(xy)
    r, c = np.clip(r, 0, paint.shape[0] - 1), np.clip(c, 0, paint.shape[1] - 1)
    return np.asarray(np.where(ins, paint[r, c], 0).reshape(f.spec.shape) > 0)


def _counts(det: np.ndarray, ref: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """(true detections at 0 and 1 cell tolerance, detections, refs found at 0 and 1 cell, refs)."""
    d, t = det & seen, ref & seen
    grow = lambda a: cv2.dilate(a.astype(np.uint8), K3).astype(bool)  # noqa: E731
    return np.array([(d & t).sum(), (d & grow(t)).sum(), d.sum(), (t & d).sum(), (t & grow(d)).sum(), t.sum()])


def bench_agreement(world: World, log: Path, every: int = 20, threshold: float = 0.3) -> None:
    """Markings from images vs the world's paint and vs the ready-made layer, summed over snapshots."""
    ready, images = Fuser(params=FusionParams(camera_images="never")), Fuser(params=FusionParams(camera_images="only"))
    acc = {k: np.zeros(6) for k in ("ready/world", "images/world", "images/ready")}
    seen_cells = {"ready": 0, "images": 0}
    with open_log(log) as replay:
        for k, frame in enumerate(replay.frames(prefetch=False)):
            ready.update(frame)
            images.update(frame)
            if k % every != every - 1:
                continue
            truth = _paint_truth(world, images)
            ma, na = _crop(ready, "markings"), _crop(ready, "markings_n") > 0.5
            mb, nb = _crop(images, "markings"), _crop(images, "markings_n") > 0.5
            acc["ready/world"] += _counts(ma > threshold, truth, na)
            acc["images/world"] += _counts(mb > threshold, truth, nb)
            acc["images/ready"] += _counts(mb > threshold, ma > threshold, na & nb)
            seen_cells["ready"] += int(na.sum())
            seen_cells["images"] += int(nb.sum())
    print(f"markings agreement (paint = channel > {threshold}; sums over snapshots every {every} frames; cells seen:"
          f" ready-made {seen_cells['ready']}, images {seen_cells['images']}):")
    for name, (tp0, tp1, nd, rf0, rf1, nt) in acc.items():
        print(f"  {name:13s} precision {tp0 / max(nd, 1):.2f} (1-cell tolerance {tp1 / max(nd, 1):.2f}), "
              f"recall {rf0 / max(nt, 1):.2f} (1-cell {rf1 / max(nt, 1):.2f}); {int(nd)} detected, {int(nt)} true")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", choices=["front", "ring"], default="front")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--world", type=Path, default=None, help="a `mapcheck simulate world` folder")
    ap.add_argument("--render-images", type=int, default=30)
    ap.add_argument("--keep", type=Path, default=None, help="write the drive log here (else a temp folder)")
    ap.add_argument("--cv-threads", type=int, default=1, help="OpenCV threads (a drive uses OpenCV's default)")
    ap.add_argument("--render-only", action="store_true", help="only the simulator's render cost")
    args = ap.parse_args()
    cv2.setNumThreads(args.cv_threads)
    with tempfile.TemporaryDirectory() as tmp:
        wdir = args.world
        if wdir is None:
            from mapcheck.sim.synth import simulate_world

            wdir = Path(tmp) / "world"
            simulate_world(wdir, seed=1, size_m=400.0)
        world = load_world(wdir)
        log = args.keep or Path(tmp) / "drive.mcap"
        cfg = DriveConfig(duration_s=args.seconds, seed=args.seed, camera_images=args.rig)
        t0 = time.perf_counter()
        summary = simulate_drive(wdir, log, cfg)
        n_img = sum(v for k, v in summary.messages.items() if k.endswith("/compressed"))
        print(f"drive {args.seconds:g} s ({summary.distance_m:.0f} m), {n_img} images, "
              f"{time.perf_counter() - t0:.1f} s to simulate, log {log.stat().st_size / 1e6:.0f} MB")
        bench_render(world, summary.ego_trace, CameraRigConfig.preset(args.rig), args.render_images)
        if args.render_only:
            return
        bench_path(log)
        bench_agreement(world, log)


if __name__ == "__main__":
    sys.exit(main())
