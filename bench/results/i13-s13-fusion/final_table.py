import json, numpy as np
pairs = [("tum-fr1-rpy (116)", "tum-default", "tum-final"), ("7-Scenes-50 (45)", "7s-default", "7s-ray20"),
         ("small (24)", "small-default", "small-ray20"), ("office (300)", "office-nofuse", "office-ray20"),
         ("office off-path (120)", "eval-off", "off-ray20"), ("office-moving (300)", "om-default", "om-fuse"),
         ("office seed 1 off-path (300)", "off1-default", "off1-fuse")]
def cell(d, th):
    r = json.load(open(f'/tmp/s13/{d}/results.json'))['rows'][0]['queries']
    acc = [q['status'] == 'localized' and (q['info'].get('confidence') or 0) >= th for q in r]
    t = np.array([q['error_t_m'] if a else np.inf for q, a in zip(r, acc)]); R = np.array([q['error_r_deg'] if a else np.inf for q, a in zip(r, acc)])
    wrong = sum(a and not (q['error_t_m'] < .25 and q['error_r_deg'] < 5) for q, a in zip(r, acc))
    return f"{100*np.mean((t<.05)&(R<2)):.1f} %, {100*np.median(t):.2f} cm / {np.median(R):.3f}°, {sum(acc)}, {wrong}"
for name, a, b in pairs:
    print(f"| {name} | {cell(a, 0.87)} | {cell(b, 0.90)} |")
