"""Offline: the verdict's gates + calibrated confidence vs a refitted confidence (with or without
the gates), threshold by #19's rule, on the dumps of /tmp/s12/d (engine at min_confidence 0)."""
import pickle, glob, sys, numpy as np
sys.path.insert(0, '/work/main/bench')
from calibrate_fit import fit_logistic
from cloudvision_vps.server.engine import calibration as cal
FEATURES = ["support", "log_inliers", "margin", "log_sigma_t"]
FIT = ['small', 'small1', 'small2', 'small3', 'office', 'neg-small1-small', 'neg-small-small1',
       'neg-small2-small3', 'neg-small-office']
BENCH = ['tum', '7s', 'om', 'hard', 'off']
EXTRA = sys.argv[1].split(',') if len(sys.argv) > 1 and sys.argv[1] else []
sets = {f.split('/')[-1][:-4]: pickle.load(open(f, 'rb')) for f in glob.glob('/tmp/s12/d/*.pkl')}
def gate(v, n):
    s = v['support']
    return s >= 0.3 or (n >= 20 and s >= 0.2) or (n >= 60 and s >= 0.05)
samples = {}
for name, rows in sets.items():
    out = []
    for r in rows:
        if r['best'] is None or r['vf'] is None: continue
        a = r['atts'][r['best']]; e = a['e_T']
        right = (not r['neg']) and e[0] < cal.CORRECT_M and e[1] < cal.CORRECT_DEG
        ok5 = (not r['neg']) and e[0] < .05 and e[1] < 2
        n = int(round(np.expm1(r['vf']['log_inliers'])))
        out.append(dict(x=[r['vf'][k] for k in FEATURES], right=right, ok5=ok5, gate=gate(r['vf'], n),
                        conf=r['conf'], loc0=r['status'] == 'localized'))
    samples[name] = (out, len(rows))
def prob(w, x): return 1 / (1 + np.exp(-np.clip(w[0] + np.asarray(x) @ w[1:], -50, 50)))
fitnames = FIT + EXTRA
X = np.array([s['x'] for n in fitnames for s in samples[n][0]]); y = np.array([float(s['right']) for n in fitnames for s in samples[n][0]])
Xg = np.array([s['x'] for n in fitnames for s in samples[n][0] if s['gate']]); yg = np.array([float(s['right']) for n in fitnames for s in samples[n][0] if s['gate']])
w_all = fit_logistic(X, y); w_gate = fit_logistic(Xg, yg)
w_cur = np.array([cal.CONFIDENCE_BIAS] + [cal.CONFIDENCE_WEIGHTS[k] for k in FEATURES])
print('fit samples', len(y), 'wrong', int((y == 0).sum()), '| gated', len(yg), 'wrong', int((yg == 0).sum()))
print('weights all  ', np.round(w_all, 3)); print('weights gated', np.round(w_gate, 3))
def score(w, use_gate, thr):
    res = {}
    for n in BENCH + ['office', 'small', 'small1', 'small2', 'small3', 'neg-small-office', 'neg-tum-7s', 'neg-7s-tum']:
        ss, N = samples[n]
        acc = [s for s in ss if (s['gate'] or not use_gate) and prob(w, s['x']) >= thr]
        res[n] = (sum(s['ok5'] for s in acc) / N * 100, len(acc), sum(not s['right'] for s in acc))
    return res
def rule(w, use_gate):
    for thr in np.arange(0.5, 1.0, 0.01):
        r = score(w, use_gate, thr)
        if all(r[n][2] <= 0.005 * max(r[n][1], 1) for n in BENCH):
            return round(float(thr), 2), r
    return None, None
rows = [('current (gates, 0.87)', score(w_cur, True, 0.87))]
for tag, w, g in [('current weights, gates, rule', w_cur, True), ('refit on gated, gates, rule', w_gate, True),
                  ('refit on all, no gates, rule', w_all, False), ('refit on all, gates, rule', w_all, True)]:
    thr, r = rule(w, g)
    rows.append((f'{tag} -> {thr}', r))
names = BENCH + ['office', 'small', 'small1', 'small2', 'small3', 'neg-small-office', 'neg-tum-7s', 'neg-7s-tum']
print('| variant | ' + ' | '.join(names) + ' |')
for tag, r in rows:
    if r is None: print(f'| {tag} | none |'); continue
    print(f'| {tag} | ' + ' | '.join(f"{r[n][0]:.1f} ({r[n][1]}, {r[n][2]}w)" for n in names) + ' |')
