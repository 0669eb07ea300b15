"""Per query, one process: A = every BLAS on 1 thread (the engine's default now), B = every
BLAS on 2 (threadpoolctl), order alternated; poses compared exactly; wall and CPU totals."""
import sys
import json
import logging
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[3]))  # bench/ (calibrate_dump)
import numpy as np
from threadpoolctl import threadpool_limits, threadpool_info
import calibrate_dump as cd
from cloudvision_vps.server.engine import Localizer, PreparedMap
setname, qpath, fmt, prep, out = sys.argv[1:6]
reps = int(sys.argv[6]) if len(sys.argv) > 6 else 1
eng = json.loads(sys.argv[7]) if len(sys.argv) > 7 else {}
logging.basicConfig(level=logging.WARNING)
loc = Localizer.from_config(eng)
prepared = PreparedMap.load(prep)
qs = cd.read_queries(qpath, fmt, set(prepared.names), None)
q0 = qs.queries[0]; loc.localize(prepared, q0.load_rgb(), q0.camera)  # every library loaded
print([(i['filepath'].split('/')[-1], i['num_threads']) for i in threadpool_info()])
rows = []
for k, q in enumerate(qs.queries):
    img = q.load_rgb()
    rec = {'name': q.name, 'A': [], 'B': []}
    for rep in range(reps):
        for on in ((True, False) if (k + rep) % 2 == 0 else (False, True)):
            with threadpool_limits(limits=1 if on else 2, user_api='blas'):
                r = loc.localize(prepared, img, q.camera)
            rec['A' if on else 'B'].append(dict(total=r.timings_ms['total'], cpu=r.details['cpu_ms']['total'],
                 status=r.status, T=None if r.T_map_cam is None else r.T_map_cam.matrix().tolist(), conf=r.confidence,
                 stages=dict(r.timings_ms), cpus=r.details['cpu_ms']))
    rows.append(rec)
json.dump(rows, open(out, 'w'))
same = sum(all(a['status'] == b['status'] and a['T'] == b['T'] for a, b in zip(r['A'], r['B'])) for r in rows)
a = np.array([np.median([x['total'] for x in r['A']]) for r in rows]); b = np.array([np.median([x['total'] for x in r['B']]) for r in rows])
ca = np.array([np.median([x['cpu'] for x in r['A']]) for r in rows]); cb = np.array([np.median([x['cpu'] for x in r['B']]) for r in rows])
print(f"{setname}: n {len(rows)} identical {same}; wall p50 1/2 threads {np.median(a):.0f}/{np.median(b):.0f} = {np.median(a)/np.median(b):.2f}; "
      f"p95 {np.percentile(a,95):.0f}/{np.percentile(b,95):.0f} = {np.percentile(a,95)/np.percentile(b,95):.2f}; "
      f"per-query ratio median {np.median(a/b):.2f}; cpu p50 {np.median(ca):.0f}/{np.median(cb):.0f} = {np.median(ca)/np.median(cb):.2f}")
for st in ('init', 'align', 'select', 'extract', 'verify', 'retrieve'):
    sa = np.median([np.median([x['cpus'][st] for x in r['A']]) for r in rows]); sb = np.median([np.median([x['cpus'][st] for x in r['B']]) for r in rows])
    wa = np.median([np.median([x['stages'][st] for x in r['A']]) for r in rows]); wb = np.median([np.median([x['stages'][st] for x in r['B']]) for r in rows])
    print(f"  {st}: cpu {sa:.1f}/{sb:.1f} wall {wa:.1f}/{wb:.1f}")
