import json, sys
sets = sys.argv[1:]
for th in (0.87, 0.88, 0.89, 0.90, 0.91):
    cells = []
    for d in sets:
        r = json.load(open(f'/tmp/s13/{d}/results.json'))['rows'][0]['queries']
        loc = [q for q in r if q['status'] == 'localized' and (q['info'].get('confidence') or 0) >= th]
        wrong = sum(not (q['error_t_m'] < .25 and q['error_r_deg'] < 5) for q in loc)
        within = sum(q['error_t_m'] < .05 and q['error_r_deg'] < 2 for q in loc)
        cells.append(f"{d} {100*within/len(r):.1f}% {wrong}/{len(loc)}")
    print(th, " | ".join(cells))
