"""Support bins of lowsup.py output: the PnP start vs the aligned pose (session record)."""
import pickle, sys, numpy as np
rows = pickle.load(open(sys.argv[1], 'rb'))
ok = lambda e: e is not None and e[0] < .05 and e[1] < 2
print('n', len(rows), 'ok', sum(ok(r['err']) for r in rows))
lo = []
for r in rows:
    if r['status'] != 'localized': continue
    b = r['best']; a = r['atts'][b]
    lo.append((r['support'], a['e_start'][1], a['e_T'][1], a['e_start'][0], a['e_T'][0], a['src'][:4]))
lo = np.array([x[:5] for x in lo])
for lo_s, hi_s in [(0, .2), (.2, .3), (.3, .5), (.5, 1.01)]:
    m = (lo[:, 0] >= lo_s) & (lo[:, 0] < hi_s)
    if m.sum():
        print(f"support {lo_s}-{hi_s}: n {m.sum()} start rot med {np.median(lo[m,1]):.3f} final {np.median(lo[m,2]):.3f}  start t {np.median(lo[m,3])*100:.2f} final {np.median(lo[m,4])*100:.2f}",
              'ok start', np.sum((lo[m,1]<2)&(lo[m,3]<.05)), 'ok final', np.sum((lo[m,2]<2)&(lo[m,4]<.05)))
