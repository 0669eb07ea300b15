"""Session record (python blurcmp.py BASE.pkl VARIANT.pkl ...): dump2.py outputs paired at min_confidence 0.87."""
import pickle, sys, numpy as np
ok = lambda e: e is not None and e[0] < .05 and e[1] < 2
def st(p, thr=0.87):
    rows = pickle.load(open(p,'rb'))
    e = {r['name']: r['err'] for r in rows if r['status']=='localized' and r['conf']>=thr}
    ts = [e[r['name']][0] if r['name'] in e else np.inf for r in rows]; rs = [e[r['name']][1] if r['name'] in e else np.inf for r in rows]
    return e, f"{sum(ok(x) for x in e.values())} within, {len(e)} localized, {np.median(ts)*100:.2f} cm / {np.median(rs):.3f} deg"
A, sa = st(sys.argv[1]); print('base', sa)
for p in sys.argv[2:]:
    B, sb = st(p)
    names = set(A) | set(B)
    ga = sum(ok(A.get(n)) and not ok(B.get(n)) for n in names); gb = sum(ok(B.get(n)) and not ok(A.get(n)) for n in names)
    dr = np.array([B[n][1] - A[n][1] for n in set(A) & set(B)])
    print(p.split('/')[-1], sb, f"gained {gb} lost {ga}, rotation paired {np.median(dr):+.3f}, better on {np.mean(dr<0)*100:.0f} %")
