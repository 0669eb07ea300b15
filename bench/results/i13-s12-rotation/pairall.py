"""Paired (5 cm, 2 deg) and rotation of the tum-fr1-rpy variants against the default eval (session record, /tmp paths of 18 Dec)."""
import json, sys, numpy as np
def load(p, label):
    r = json.load(open(p))
    row = [x for x in r['rows'] if x['label'] == label][0]
    return {q['name'].rsplit('.jpg', 1)[0]: q for q in row['queries']}, row
def e(q):
    return (q['error_t_m'], q['error_r_deg']) if q['status'] == 'localized' and q['error_t_m'] is not None else (np.inf, np.inf)
ok = lambda x: x[0] < .05 and x[1] < 2
A, _ = load('/tmp/s11/tum-default/results.json', 'ours (LiDAR map)')
for name, path, label in [('kp640', '/tmp/s12/tum-kp640/results.json', 'ours (LiDAR map)'),
                          ('aw0.03', '/tmp/s12/tum-aw/results.json', 'ours (LiDAR map) [aw003]'),
                          ('aw0.3', '/tmp/s12/tum-aw/results.json', 'ours (LiDAR map) [aw03]'),
                          ('aw1', '/tmp/s12/tum-aw/results.json', 'ours (LiDAR map) [aw1]'),
                          ('m5', '/tmp/s12/tum-m5/results.json', 'ours (LiDAR map)'),
                          ('m10', '/tmp/s12/tum-m10/results.json', 'ours (LiDAR map)'),
                          ('m5d', '/tmp/s12/tum-m5d/results.json', 'ours (LiDAR map)'),
                          ('m10d', '/tmp/s12/tum-m10d/results.json', 'ours (LiDAR map)')]:
    B, row = load(path, label)
    ga = sum(ok(e(A[n])) and not ok(e(B[n])) for n in A); gb = sum(ok(e(B[n])) and not ok(e(A[n])) for n in A)
    dr = np.array([e(B[n])[1] - e(A[n])[1] for n in A if np.isfinite(e(A[n])[1]) and np.isfinite(e(B[n])[1])])
    nok = sum(ok(e(B[n])) for n in B); loc = sum(B[n]['status'] == 'localized' for n in B)
    ts = [e(B[n])[0] for n in B]; rs = [e(B[n])[1] for n in B]
    print(f"| {name} | {100*nok/116:.1f} % | {np.median(ts)*100:.2f} cm / {np.median(rs):.3f}° | {loc} | {gb} / {ga} | {np.median(dr):+.3f}°, better on {np.mean(dr<0)*100:.0f} % of {len(dr)} |")
