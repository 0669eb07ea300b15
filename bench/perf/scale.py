"""Section 3: scale. A real PreparedMap padded with synthetic database images up to 1k, 10k
and 100k images; each padded map is saved, then loaded and queried in a fresh process
(``python scale.py child ...``) so that its load time and resident memory are its own.

Synthetic images ("distractors"): random unit global descriptors (cosine ~0 to any real
query, so retrieval still has to search all of them), camera poses 1 km and more away from
the real scene (so no pose-based reference search picks them), and a small payload of cached
reference samples and lifted keypoints each (``ref_per_image``, ``kp_per_image``; the real
images keep their full payload). The padded map is memory-mapped on load like the server
does, so the payload's size on disk matters little for the resident memory; the report gives
both, and ``full_density_mb_per_image`` = the real map's payload per image + the measured
resident overhead per image.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import percentiles, rss_mb  # noqa: E402

log = logging.getLogger(__name__)


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in Path(path).iterdir() if f.is_file()) / 2**20


def pad_prepared(pm, num_images: int, ref_per_image: int = 32, kp_per_image: int = 8,
                 seed: int = 0):
    """``pm`` (a PreparedMap with M <= num_images images) plus ``num_images - M`` synthetic
    images -> a new PreparedMap (the real images first, unchanged)."""
    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.server.engine import PreparedMap
    from cloudvision_vps.server.engine.retrieve import build_index

    m = pm.num_images
    k = num_images - m
    if k < 0:
        raise ValueError(f"num_images={num_images} is below the real map's {m} images")
    rng = np.random.default_rng(seed)
    d = pm.descriptors.shape[1]
    desc = rng.standard_normal((k, d)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    # camera centres on a 1 km-spaced grid far from the scene; each sees its own points
    centres = 1000.0 * (1 + np.stack([np.arange(k) % 300, np.arange(k) // 300, np.zeros(k)], 1))
    poses = [Pose(np.eye(3), c) for c in centres]
    n_pts = k * ref_per_image
    pts = (np.repeat(centres, ref_per_image, 0)
           + rng.uniform(-5, 5, (n_pts, 3)) + [0, 0, 8]).astype(np.float32)
    n_real_pts = len(pm.points)
    ref_ids = (n_real_pts + np.arange(n_pts)).astype(np.int32)
    real_rows = int(pm.ref_indptr[-1])
    pick = rng.integers(0, max(real_rows, 1), n_pts)  # features copied from real samples
    ref_feats = [np.concatenate([np.asarray(f), np.asarray(f)[pick]]) for f in pm.ref_features]
    ref_conf = np.concatenate([np.asarray(pm.ref_conf), np.asarray(pm.ref_conf)[pick]])
    n_kp = k * kp_per_image
    kp_pick = rng.integers(0, max(len(pm.kp_xyz), 1), n_kp)
    kp_xyz = np.concatenate([np.asarray(pm.kp_xyz),
                             pts[rng.integers(0, max(n_pts, 1), n_kp)] if n_pts else
                             np.zeros((n_kp, 3), np.float32)])
    kp_desc = np.concatenate([np.asarray(pm.kp_desc), np.asarray(pm.kp_desc)[kp_pick]])
    descriptors = np.concatenate([np.asarray(pm.descriptors), desc])
    cam = pm.cameras[0]
    info = {**pm.info, "bench_padding": {"real_images": m, "synthetic_images": k,
                                         "ref_per_image": ref_per_image, "kp_per_image": kp_per_image}}
    return PreparedMap(
        names=list(pm.names) + [f"synthetic-{i:06d}" for i in range(k)],
        cameras=list(pm.cameras) + [cam] * k,
        T_map_cam=list(pm.T_map_cam) + poses,
        points=np.concatenate([np.asarray(pm.points), pts]),
        descriptors=descriptors,
        index=build_index(descriptors, pm.info.get("index_type", "flat")),
        strides=pm.strides,
        ref_indptr=np.concatenate([pm.ref_indptr, real_rows + ref_per_image * np.arange(1, k + 1)]),
        ref_point_ids=np.concatenate([np.asarray(pm.ref_point_ids), ref_ids]),
        ref_features=ref_feats, ref_conf=ref_conf,
        kp_indptr=np.concatenate([pm.kp_indptr, int(pm.kp_indptr[-1]) + kp_per_image * np.arange(1, k + 1)]),
        kp_xyz=kp_xyz, kp_desc=kp_desc, info=info,
    )


def real_payload_mb_per_image(folder: Path, num_images: int) -> float:
    """Bytes on disk per database image of a real (unpadded) prepared map, MiB."""
    return folder_mb(folder) / max(num_images, 1)


def measure(pm, sizes: list[int], work: Path, queries, engine_options: dict,
            ref_per_image: int, kp_per_image: int, timeout_s: float = 1800.0) -> list[dict]:
    """For each size: pad, save, then load + query in a child process -> one row each."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    qfile = work / "queries.json"
    qfile.write_text(json.dumps([{"path": str(q.image_path), "camera": q.camera.to_dict(),
                                  "T": q.T_map_cam.matrix().tolist(), "name": q.name} for q in queries]))
    rows = []
    for n in sizes:
        t0 = time.perf_counter()
        padded = pad_prepared(pm, n, ref_per_image, kp_per_image)
        folder = work / f"padded-{n}"
        shutil.rmtree(folder, ignore_errors=True)
        padded.save(folder)
        gen_s = time.perf_counter() - t0
        del padded
        disk = folder_mb(folder)
        cmd = [sys.executable, str(Path(__file__).resolve()), "child", str(folder), str(qfile),
               json.dumps(engine_options)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")})
        shutil.rmtree(folder, ignore_errors=True)
        if proc.returncode != 0:
            raise RuntimeError(f"scale child for {n} images failed:\n{proc.stderr[-3000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row.update(num_images=n, generate_s=gen_s, disk_mb=disk, disk_mb_per_image=disk / n)
        rows.append(row)
        log.info("scale %d: %s", n, {k: row[k] for k in ("load_s", "map_rss_mb")})
    return rows


def _ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t0)


def _child(folder: str, qfile: str, options: str) -> int:
    """Load one padded map (mmap, as the server does) and localize the queries on it."""
    import resource

    from cloudvision_vps.evaluation.queries import load_rgb
    from cloudvision_vps.geometry import Camera, Pose, pose_errors
    from cloudvision_vps.server.engine import Localizer, PreparedMap

    queries = json.loads(Path(qfile).read_text())
    images = [load_rgb(Path(q["path"])) for q in queries]
    loc = Localizer.from_config(json.loads(options))
    rss0 = rss_mb()
    t0 = time.perf_counter()
    pm = PreparedMap.load(folder)
    load_s = time.perf_counter() - t0
    rss1 = rss_mb()
    cam0 = Camera.from_dict(queries[0]["camera"])
    loc.localize(pm, images[0], cam0)  # warm-up
    ret, tot, et, er = [], [], [], []
    for q, img in zip(queries, images):
        res = loc.localize(pm, img, Camera.from_dict(q["camera"]))
        ret.append(res.timings_ms.get("retrieve", np.nan))
        tot.append(res.timings_ms.get("total", np.nan))
        e = pose_errors(res.T_map_cam if res.localized else None, Pose.from_matrix(np.asarray(q["T"])))
        et.append(e[0])
        er.append(e[1])
    rss2 = rss_mb()
    # the two calls whose work grows with the number of images, timed alone (less noisy
    # than whole queries on a loaded machine)
    from cloudvision_vps.server.engine import retrieve

    qdesc = loc.global_net(images[0])
    search_ms = [_ms(lambda: retrieve.search(pm.index, qdesc, 4)) for _ in range(20)]
    near_ms = [_ms(lambda: retrieve.references_near_prior(pm.camera_centres, pm.T_map_cam[0], 4, 5.0, 60.0))
               for _ in range(5)]
    from common import accuracy

    print(json.dumps({
        "load_s": load_s, "rss_before_load_mb": rss0, "rss_after_load_mb": rss1,
        "rss_after_queries_mb": rss2, "map_rss_mb": rss2 - rss0,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "retrieval_ms": percentiles(ret), "total_ms": percentiles(tot),
        "accuracy": accuracy(et, er), "loadavg": os.getloadavg()[0],
        "faiss_search_ms": percentiles(search_ms), "references_near_pose_ms": percentiles(near_ms),
    }, default=lambda x: None if isinstance(x, float) else str(x)))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "child":
        raise SystemExit(_child(*sys.argv[2:]))
    raise SystemExit("usage: scale.py child PREPARED_DIR QUERIES_JSON ENGINE_OPTIONS_JSON "
                     "(started by run.py)")
