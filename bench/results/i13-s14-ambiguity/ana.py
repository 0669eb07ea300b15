import pickle, sys, numpy as np
def err(P, T):
    dt = np.linalg.norm(P[:3,3]-T[:3,3]); R = P[:3,:3]@T[:3,:3].T
    return dt, np.degrees(np.arccos(np.clip((np.trace(R)-1)/2,-1,1)))
def load(f):
    rows = pickle.load(open(f,'rb'))
    out = []
    for r in rows:
        if 'poses' not in r or 'T_true' not in r:
            out.append(dict(name=r['name'], loc=r['localized'], conf=r['confidence'], att=[])); continue
        att = []
        for i,(P,s,k,ok) in enumerate(zip(r['poses'], r['supports'], r['sparses'] or [0]*len(r['poses']), r['success'])):
            et, er = err(P, r['T_true'])
            att.append(dict(i=i, sup=s, kp=k, ok=ok, et=et, er=er, P=P))
        out.append(dict(name=r['name'], loc=r['localized'], conf=r['confidence'], best=r['best'], att=att, msg=r['message']))
    return out
def summary(rows, thr=0.9):
    n=len(rows); right=wrong=within=0; ts=[]; rs=[]
    for r in rows:
        if not r['att'] or not r['loc'] or r['conf']<thr: ts.append(np.inf); rs.append(np.inf); continue
        a = r['att'][r['best']]
        ts.append(a['et']); rs.append(a['er'])
        if a['et']>0.25 or a['er']>5: wrong+=1
        if a['et']<0.05 and a['er']<2: within+=1
    return dict(n=n, within=100*within/n, med_t=100*np.median(ts), med_r=np.median(rs), wrong=wrong, loc=sum(np.isfinite(ts)))
if __name__ == "__main__":
    for f in sys.argv[1:]:
        print(f, summary(load(f)))
