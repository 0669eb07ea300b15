import json, sys
for d in sys.argv[1:]:
    r = json.load(open(f'/tmp/s13/{d}/results.json'))['rows'][0]['queries']
    right = [q['status'] == 'localized' and q['error_t_m'] < 0.05 and q['error_r_deg'] < 2 for q in r]
    conf = [q['info'].get('confidence', 0) or 0 for q in r]
    loc = [q['status'] == 'localized' for q in r]
    out = []
    for th in (0.5, 0.75, 0.87):
        acc = [l and c >= th for l, c in zip(loc, conf)]
        out.append(f"{th}: {sum(a and g for a, g in zip(acc, right))} right / {sum(a and not g for a, g in zip(acc, right))} wrong")
    print(d, "; ".join(out))
