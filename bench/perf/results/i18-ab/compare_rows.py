import json, sys
def row(p, key="ours"):
    return {q["name"]: q for q in [r for r in json.load(open(p))["rows"] if r["key"] == key][0]["queries"]}
a, b = row(sys.argv[1]), row(sys.argv[2])
same = diff = 0
for n in a:
    x, y = a[n], b[n]
    if x["status"] == y["status"] and x["T_map_cam_est"] == y["T_map_cam_est"] and x["info"].get("confidence") == y["info"].get("confidence"):
        same += 1
    else:
        diff += 1; print("differs", n, x["status"], y["status"], x["error_t_m"], y["error_t_m"])
print(f"{same} identical (status, pose, confidence), {diff} differ, of {len(a)}")
