"""before (2 refs, no ratio test, 0.90) vs after (3 refs, ratio test, 0.70), paired per query."""
import sys, pickle, numpy as np
sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from rule2 import rows_of, would_localize, err
from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import verify
def per_query(rows, thr, amb):
    out={}
    for r in rows:
        ok='poses' in r and would_localize(r,thr)
        if ok and amb:
            T=[Pose(P[:3,:3],P[:3,3]) for P in r['poses']]; sp=r['sparses'] or [0]*len(T)
            cand=[i for i,s in enumerate(r['success']) if s]; most=max((sp[i] for i in cand), default=0)
            if most>=verify.SPARSE_MIN_INLIERS: cand=[i for i in cand if sp[i]>=verify.SPARSE_FRACTION*most]
            dense=max(r['supports'][i] for i in cand)>=verify.MIN_SUPPORT
            if verify.ambiguous_rival(T, r['supports'], sp, cand, r['best'], dense) is not None: ok=False
        out[r['name']] = err(r['T_best'], r['T_true']) if ok else (np.inf, np.inf)
    return out
def summ(d):
    e=np.array(list(d.values())); n=len(e); loc=np.isfinite(e[:,0])
    return dict(within=round(100*np.mean((e[:,0]<0.05)&(e[:,1]<2)),1), t=round(100*np.median(e[:,0]),2), r=round(float(np.median(e[:,1])),3),
                loc=int(loc.sum()), wrong=int(np.sum(loc&((e[:,0]>0.25)|(e[:,1]>5)))))
res={}
for name in sys.argv[1:]:
    b=per_query(rows_of(f'{name}-ar2.pkl'), 0.90, False); a=per_query(rows_of(f'{name}-ar3.pkl'), 0.70, True)
    rb={k for k,(t,r) in b.items() if t<0.05 and r<2}; ra={k for k,(t,r) in a.items() if t<0.05 and r<2}
    both=[k for k in b if np.isfinite(b[k][0]) and np.isfinite(a[k][0])]
    lower=sum(a[k][0]<b[k][0] for k in both); dmed=100*np.median([a[k][0]-b[k][0] for k in both])
    res[name]=dict(before=summ(b), after=summ(a), only_before=sorted(rb-ra), only_after=sorted(ra-rb), lower_t_after=f"{lower}/{len(both)}", median_change_cm=round(dmed,3))
    print(name, res[name]['before'], '->', res[name]['after'], 'only before', len(rb-ra), 'only after', len(ra-rb), 'lower t', res[name]['lower_t_after'], round(dmed,3))
import json; json.dump(res, open('pairs.json','w'), indent=1, default=str)
