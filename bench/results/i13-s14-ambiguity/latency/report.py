"""Paired latency, bd81f6b vs this commit, from cloudvision eval runs (per query latency_ms)."""
import json, os, sys, numpy as np
root, out = sys.argv[1], sys.argv[2]
rows = []
for s in ('small', 'office', 'office-off', 'tum', '7s'):
    A, B, runs = {}, {}, []
    for rep in range(1, 9):
        a, b = f'{root}/OLD-{rep}/{s}/results.json', f'{root}/NEW-{rep}/{s}/results.json'
        if not (os.path.exists(a) and os.path.exists(b)):
            continue
        qa = json.load(open(a))['rows'][0]['queries']; qb = json.load(open(b))['rows'][0]['queries']
        la = np.array([x['latency_ms'] for x in qa]); lb = np.array([x['latency_ms'] for x in qb])
        runs.append({'rep': rep, 'p50': [float(np.median(la)), float(np.median(lb))],
                     'p95': [float(np.percentile(la, 95)), float(np.percentile(lb, 95))]})
        for x in qa: A.setdefault(x['name'], []).append(x['latency_ms'])
        for x in qb: B.setdefault(x['name'], []).append(x['latency_ms'])
    names = sorted(A); a = np.array([np.median(A[n]) for n in names]); b = np.array([np.median(B[n]) for n in names])
    rng = np.random.default_rng(0)
    boot = [np.median(b[i]) / np.median(a[i]) for i in (rng.integers(0, len(a), len(a)) for _ in range(2000))]
    r50 = [r['p50'][1] / r['p50'][0] for r in runs]; r95 = [r['p95'][1] / r['p95'][0] for r in runs]
    rows.append({'set': s, 'queries': len(names), 'runs': len(runs),
                 'p50_ms_bd81f6b_now': [float(np.median(a)), float(np.median(b))],
                 'p95_ms_bd81f6b_now': [float(np.percentile(a, 95)), float(np.percentile(b, 95))],
                 'p50_ratio': float(np.median(b) / np.median(a)), 'p50_ratio_boot90': [float(np.percentile(boot, 5)), float(np.percentile(boot, 95))],
                 'p95_ratio': float(np.percentile(b, 95) / np.percentile(a, 95)),
                 'per_run_p50_ratio': r50, 'per_run_p95_ratio': r95, 'runs_detail': runs})
json.dump({'rows': rows}, open(f'{out}/summary.json', 'w'), indent=1)
lines = ['| set | queries | paired runs | p50 ms bd81f6b / now | ratio (bootstrap 90 %) | p95 ms bd81f6b / now | ratio | per-run p50 ratios |', '|---|---|---|---|---|---|---|---|']
for r in rows:
    lines.append(f"| {r['set']} | {r['queries']} | {r['runs']} | {r['p50_ms_bd81f6b_now'][0]:.0f} / {r['p50_ms_bd81f6b_now'][1]:.0f} | {r['p50_ratio']:.2f} ({r['p50_ratio_boot90'][0]:.2f}-{r['p50_ratio_boot90'][1]:.2f}) | {r['p95_ms_bd81f6b_now'][0]:.0f} / {r['p95_ms_bd81f6b_now'][1]:.0f} | {r['p95_ratio']:.2f} | {', '.join(f'{x:.2f}' for x in r['per_run_p50_ratio'])} |")
open(f'{out}/table.md', 'w').write('\n'.join(lines) + '\n')
print('\n'.join(lines))
