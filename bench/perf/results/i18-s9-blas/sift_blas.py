"""SIFT + PnP baseline, one process, per query: every BLAS on 1 vs 2 threads (threadpoolctl),
order alternated; poses compared; wall and CPU per query."""
import sys
import time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[3]))  # bench/ (calibrate_dump)
import numpy as np
from threadpoolctl import threadpool_limits, threadpool_info
import calibrate_dump as cd
from cloudvision_vps.mapstore.format import read_map
from cloudvision_vps.evaluation.runner import EvalOptions, build_row
m = read_map(sys.argv[1])
opts = EvalOptions()
cache = {}
row = build_row("sift", {"lidar": m}, opts, cache)
qs = cd.read_queries(sys.argv[2], sys.argv[3], {im.name for im in m.images}, None)
import cv2, faiss  # every OpenBLAS loaded
print([(i['filepath'].split('/')[-1], i['num_threads']) for i in threadpool_info()])
A, B, same = [], [], 0
for k, q in enumerate(qs.queries):
    img = q.load_rgb(); res = {}
    for on in ((1, 2) if k % 2 == 0 else (2, 1)):
        with threadpool_limits(limits=on, user_api='blas'):
            t0, c0 = time.perf_counter(), time.process_time()
            T, info = row.localize(img, q.camera)
            res[on] = (1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0), None if T is None else T.matrix())
    A.append(res[1][:2]); B.append(res[2][:2])
    same += (res[1][2] is None and res[2][2] is None) or (res[1][2] is not None and res[2][2] is not None and np.array_equal(res[1][2], res[2][2]))
A, B = np.array(A), np.array(B)
print(f"n {len(A)} same pose {same}; wall p50 1/2 threads {np.median(A[:,0]):.1f}/{np.median(B[:,0]):.1f}; cpu p50 {np.median(A[:,1]):.1f}/{np.median(B[:,1]):.1f}")
