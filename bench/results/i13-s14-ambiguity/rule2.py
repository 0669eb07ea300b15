"""Offline verdict with the ratio test (the repo's verify.ambiguous_rival) and min_confidence thr."""
import sys, pickle, numpy as np
sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from ana import err
from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import verify
def rows_of(f):
    return pickle.load(open(f,'rb'))
def would_localize(r, thr):
    if r['localized']: return r['confidence'] >= thr
    m = r['message'] or ''
    return m.startswith('confidence') and r['confidence'] >= thr
def evaluate(rows, thr=0.9, amb=True, sup_ratio=None, kp_ratio=None):
    if sup_ratio: verify.AMBIGUOUS_SUPPORT = sup_ratio
    if kp_ratio: verify.AMBIGUOUS_INLIERS = kp_ratio
    n=len(rows); within=wrong=loc=0; ts=[]; rs=[]; lost=[]; wrongs=[]
    for r in rows:
        ok = 'poses' in r and would_localize(r, thr)
        if ok and amb:
            T=[Pose.from_matrix(P) if hasattr(Pose,'from_matrix') else Pose(P[:3,:3],P[:3,3]) for P in r['poses']]
            sp = r['sparses'] or [0]*len(T)
            cand=[i for i,s in enumerate(r['success']) if s]
            most=max((sp[i] for i in cand), default=0)
            if most >= verify.SPARSE_MIN_INLIERS: cand=[i for i in cand if sp[i] >= verify.SPARSE_FRACTION*most]
            dense = max(r['supports'][i] for i in cand) >= verify.MIN_SUPPORT
            riv = verify.ambiguous_rival(T, r['supports'], sp, cand, r['best'], dense)
            if riv is not None:
                ok=False; et,er=err(r['T_best'], r['T_true']); lost.append((r['name'][:17], round(et,3)))
        if not ok: ts.append(np.inf); rs.append(np.inf); continue
        et,er = err(r['T_best'], r['T_true']); loc+=1; ts.append(et); rs.append(er)
        if et>0.25 or er>5: wrong+=1; wrongs.append((r['name'][:17], round(et,2), round(r['confidence'],3)))
        within += (et<0.05 and er<2)
    return dict(within=round(100*within/n,1), t_cm=round(100*np.median(ts),2), r=round(float(np.median(rs)),3), loc=loc, wrong=wrong, n=n), lost, wrongs
if __name__=="__main__":
    import argparse
    ap=argparse.ArgumentParser(); ap.add_argument('files', nargs='+'); ap.add_argument('--thr', type=float, nargs='+', default=[0.9])
    ap.add_argument('--noamb', action='store_true'); ap.add_argument('--sup', type=float); ap.add_argument('--kp', type=float)
    a=ap.parse_args()
    data={f:rows_of(f) for f in a.files}
    for thr in a.thr:
        print('thr', thr)
        for f in a.files:
            s,lost,w=evaluate(data[f], thr, not a.noamb, a.sup, a.kp)
            print(f"   {f:16s} {s} lost {lost if len(lost)<6 else len(lost)} wrong {w}")
