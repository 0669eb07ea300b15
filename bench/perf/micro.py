"""Micro-benchmarks of the engine's hot native calls, for changes that are not settings
(evidence for optimisation suggestions; the engine is not modified):

- SIFT ``detectAndCompute`` at full resolution vs 320 px max side, float vs uint8 descriptors;
- ratio-test matching: brute force (as the engine) vs FLANN (KD-trees), and 4 x per-reference
  vs one pooled brute-force call;
- the dense network through onnxruntime: intra-op threads 1 vs 2, input at 640 vs 320 px,
  graph optimisation levels, thread spinning;
- the pose-based reference search over 1k / 10k / 100k database poses, as the engine does it
  and with the centres / axes precomputed.

    python bench/perf/micro.py [--images N] [--repeat R]   (JSON on stdout)

Every number is the median wall time (ms) over the images x repeats, with the load average.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _median_ms(fn, args_list, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        for a in args_list:
            t0 = time.perf_counter()
            fn(a)
            ts.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(ts))


def sift_and_matching(images: list[np.ndarray], repeat: int) -> dict:
    import cv2

    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
    half = [cv2.resize(g, (320, 240), interpolation=cv2.INTER_AREA) for g in gray]
    sift = cv2.SIFT_create(nfeatures=1000)
    sift_u8 = cv2.SIFT_create(1000, 3, 0.04, 10, 1.6, cv2.CV_8U)  # positional in OpenCV 5
    out = {
        "sift_640_ms": _median_ms(lambda g: sift.detectAndCompute(g, None), gray, repeat),
        "sift_320_ms": _median_ms(lambda g: sift.detectAndCompute(g, None), half, repeat),
        "sift_640_uint8_ms": _median_ms(lambda g: sift_u8.detectAndCompute(g, None), gray, repeat),
    }
    descs = [sift.detectAndCompute(g, None)[1] for g in gray]
    descs_u8 = [sift_u8.detectAndCompute(g, None)[1] for g in gray]
    q, refs = descs[0], descs[1:5] if len(descs) >= 5 else descs[1:]
    q8, refs8 = descs_u8[0], descs_u8[1:1 + len(refs)]
    bf = cv2.BFMatcher(cv2.NORM_L2)
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 32})
    pooled = np.concatenate(refs)
    out.update({
        "num_refs": len(refs), "keypoints_per_image": int(np.mean([len(d) for d in descs])),
        "bf_4x_per_reference_ms": _median_ms(lambda _: [bf.knnMatch(q, r, k=2) for r in refs], [0], repeat * 3),
        "bf_pooled_ms": _median_ms(lambda _: bf.knnMatch(q, pooled, k=2), [0], repeat * 3),
        "bf_4x_uint8_ms": _median_ms(lambda _: [bf.knnMatch(q8, r, k=2) for r in refs8], [0], repeat * 3),
        "flann_4x_per_reference_ms": _median_ms(lambda _: [flann.knnMatch(q, r, k=2) for r in refs], [0], repeat * 3),
    })
    return out


def onnx_dense(images: list[np.ndarray], repeat: int) -> dict:
    import cv2
    import onnxruntime as ort

    from cloudvision_vps.server.engine.networks import _to_input, resolve_model

    path = str(resolve_model("default", "dense_features"))
    gpath = str(resolve_model("default", "global_descriptor"))
    x640 = [_to_input(im) for im in images]
    x320 = [_to_input(cv2.resize(im, (320, 240), interpolation=cv2.INTER_AREA)) for im in images]
    out = {}

    def sess(p, threads, level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL, spin=True):
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        so.graph_optimization_level = level
        if not spin:  # idle intra-op threads sleep instead of spinning (shared cores)
            so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        return ort.InferenceSession(p, so, providers=["CPUExecutionProvider"])

    for threads in (1, 2):
        s = sess(path, threads)
        names = [o.name for o in s.get_outputs()]
        s.run(names, {"image": x640[0]})
        out[f"dense_640_threads{threads}_ms"] = _median_ms(lambda x: s.run(names, {"image": x}), x640, repeat)
        out[f"dense_320_threads{threads}_ms"] = _median_ms(lambda x: s.run(names, {"image": x}), x320, repeat)
    s = sess(path, 2, spin=False)
    names = [o.name for o in s.get_outputs()]
    c0 = time.process_time()
    out["dense_640_threads2_nospin_ms"] = _median_ms(lambda x: s.run(names, {"image": x}), x640, repeat)
    out["dense_640_threads2_nospin_cpu_ms"] = 1e3 * (time.process_time() - c0) / (len(x640) * repeat)
    s = sess(path, 2)
    s.run(names, {"image": x640[0]})
    c0 = time.process_time()
    _median_ms(lambda x: s.run(names, {"image": x}), x640, repeat)
    out["dense_640_threads2_spin_cpu_ms"] = 1e3 * (time.process_time() - c0) / (len(x640) * repeat)
    s = sess(path, 2, ort.GraphOptimizationLevel.ORT_ENABLE_BASIC)
    names = [o.name for o in s.get_outputs()]
    out["dense_640_threads2_basic_opt_ms"] = _median_ms(lambda x: s.run(names, {"image": x}), x640, repeat)
    g = sess(gpath, 2)
    xg = [_to_input(cv2.resize(im, (320, 240), interpolation=cv2.INTER_AREA)) for im in images]
    out["global_320_threads2_ms"] = _median_ms(lambda x: g.run(["descriptor"], {"image": x}), xg, repeat)
    return out


def reference_search(sizes=(1000, 10000, 100000), repeat: int = 5) -> dict:
    """``retrieve.references_near_prior`` (stacks every database pose per call) against the
    same ranking on centres / optical axes precomputed once as (M, 3) arrays."""
    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.server.engine.retrieve import references_near_prior

    rng = np.random.default_rng(0)
    out = {}
    for m in sizes:
        poses = [Pose(np.eye(3), t) for t in rng.uniform(-50, 50, (m, 3))]
        prior = poses[0]
        centres = np.stack([T.t for T in poses])
        axes = np.stack([T.R[:, 2] for T in poses])

        def precomputed(_):
            dist = np.linalg.norm(centres - prior.t, axis=1)
            ang = np.degrees(np.arccos(np.clip(axes @ prior.R[:, 2], -1.0, 1.0)))
            ids = np.flatnonzero((dist <= 5.0) & (ang <= 60.0))
            return ids[np.argsort((dist + 0.02 * ang)[ids], kind="stable")][:4]

        a = references_near_prior(poses, prior, 4, 5.0, 60.0)
        assert np.array_equal(a, precomputed(0)), "the precomputed ranking must agree"
        out[f"{m}_engine_ms"] = _median_ms(lambda _: references_near_prior(poses, prior, 4, 5.0, 60.0), [0], repeat)
        out[f"{m}_precomputed_ms"] = _median_ms(precomputed, [0], repeat)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args(argv)
    from data import DEFAULT_CACHE, world_dataset

    ds = world_dataset(args.cache or DEFAULT_CACHE).subset(args.images)
    images = [q.load_rgb() for q in ds.queries]
    load0 = os.getloadavg()[0]
    doc = {"dataset": ds.name, "images": len(images), "loadavg_start": load0}
    doc["sift"] = sift_and_matching(images, args.repeat)
    doc["onnx"] = onnx_dense(images, args.repeat)
    doc["reference_search"] = reference_search()
    doc["loadavg_end"] = os.getloadavg()[0]
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
