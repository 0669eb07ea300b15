import json, sys, numpy as np
a = json.load(open(f'/tmp/s13/{sys.argv[1]}/results.json'))['rows'][0]['queries']
b = json.load(open(f'/tmp/s13/{sys.argv[2]}/results.json'))['rows'][0]['queries']
ok = [i for i in range(len(a)) if a[i]['status'] == b[i]['status'] == 'localized']
ta = np.array([a[i]['error_t_m'] for i in ok]) * 100; tb = np.array([b[i]['error_t_m'] for i in ok]) * 100
ra = np.array([a[i]['error_r_deg'] for i in ok]); rb = np.array([b[i]['error_r_deg'] for i in ok])
print(f"{len(ok)} both localized; t: after<before {np.sum(tb < ta)}, median diff {np.median(tb - ta):+.3f} cm, mean {np.mean(tb-ta):+.3f}; "
      f"R: after<before {np.sum(rb < ra)}, median diff {np.median(rb - ra):+.4f} deg")
