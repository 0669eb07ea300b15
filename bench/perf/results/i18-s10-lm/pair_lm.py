"""Per query, one process: A = the LM, sampling and distortion code of a7134b2, B = the
working tree's; order alternated per query; statuses and poses compared; CPU p50 per stage.

    git show a7134b2:server/engine/sampling.py > OLD/sampling_old.py
    git show a7134b2:geometry/camera.py > OLD/camera_old.py
    git show a7134b2:server/engine/lm.py \
        | sed 's/^from \\.sampling import/from sampling_old import/' > OLD/lm_old.py
    .venv/bin/python pair_lm.py OLD SET QUERIES FORMAT PREPARED [REPEATS]

(``verify`` calls ``lm.evaluate`` of the working tree in both arms.)
"""
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))  # bench/ (calibrate_dump)
old_dir, setname, qpath, fmt, prep = sys.argv[1:6]
reps = int(sys.argv[6]) if len(sys.argv) > 6 else 1
sys.path.insert(0, old_dir)
import numpy as np  # noqa: E402

import calibrate_dump as cd  # noqa: E402
import camera_old  # noqa: E402
import lm_old  # noqa: E402
from cloudvision_vps.geometry import camera as cam_new  # noqa: E402
from cloudvision_vps.server.engine import Localizer, PreparedMap  # noqa: E402
from cloudvision_vps.server.engine import lm as lm_new  # noqa: E402

logging.basicConfig(level=logging.WARNING)
loc = Localizer.from_config({"num_threads": 1})
prepared = PreparedMap.load(prep)
qs = cd.read_queries(qpath, fmt, set(prepared.names), None)
NEW = (lm_new.align, cam_new._distort_radial)
OLD = (lm_old.align, camera_old._distort_radial)


def use(fns):
    lm_new.align, cam_new._distort_radial = fns


q0 = qs.queries[0]
loc.localize(prepared, q0.load_rgb(), q0.camera)
rows = []
for k, q in enumerate(qs.queries):
    img = q.load_rgb()
    rec = {'A': [], 'B': []}
    for rep in range(reps):
        for a in ((True, False) if (k + rep) % 2 == 0 else (False, True)):
            use(OLD if a else NEW)
            r = loc.localize(prepared, img, q.camera)
            rec['A' if a else 'B'].append(dict(cpu=dict(r.details['cpu_ms']), status=r.status,
                                               T=None if r.T_map_cam is None else r.T_map_cam.matrix()))
    rows.append(rec)
use(NEW)


def same_pose(x, y):
    return (x['T'] is None) == (y['T'] is None) and (x['T'] is None or np.array_equal(x['T'], y['T']))


exact = sum(all(x['status'] == y['status'] and same_pose(x, y) for x, y in zip(r['A'], r['B'])) for r in rows)
same = sum(all(x['status'] == y['status'] for x, y in zip(r['A'], r['B'])) for r in rows)
dT = max([np.abs(x['T'] - y['T']).max() for r in rows for x, y in zip(r['A'], r['B'])
          if x['T'] is not None and y['T'] is not None] or [0])
out = f"{setname}: n {len(rows)} x {reps}: same status {same}, bit-identical {exact}, max|dT| {dT:.1e};"
for st in ('total', 'align', 'init', 'extract'):
    a = np.median([np.median([x['cpu'][st] for x in r['A']]) for r in rows])
    b = np.median([np.median([x['cpu'][st] for x in r['B']]) for r in rows])
    pq = np.median([np.median([x['cpu'][st] for x in r['B']]) / np.median([x['cpu'][st] for x in r['A']])
                    for r in rows])
    out += f" {st} CPU p50 {a:.1f} -> {b:.1f} ({b/a:.3f}, per-query {pq:.3f});"
print(out)
