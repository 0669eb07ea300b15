"""Session record: onnxruntime's per-node profile of a dense model (6 passes at 480 x 360, 1 thread)."""
import sys, json, glob, os, numpy as np, onnxruntime as ort, collections
so = ort.SessionOptions(); so.intra_op_num_threads = 1; so.enable_profiling = True
so.profile_file_prefix = '/tmp/s12/q/prof'
s = ort.InferenceSession(sys.argv[1], so, providers=["CPUExecutionProvider"])
x = np.random.rand(1, 3, 360, 480).astype(np.float32)
names = [o.name for o in s.get_outputs()]
for _ in range(6): s.run(names, {'image': x})
f = s.end_profiling()
ev = json.load(open(f))
agg = collections.Counter(); cnt = collections.Counter()
for e in ev:
    if e.get('cat') == 'Node' and e['name'].endswith('_kernel_time'):
        key = e['name'][:-12] + ' [' + e['args'].get('op_name', '') + ']'
        agg[key] += e['dur']; cnt[key] += 1
tot = sum(agg.values())
for k, v in agg.most_common(15):
    print(f"{v / tot * 100:5.1f} %  {v / cnt[k] / 1e3:7.2f} ms  {k}")
os.remove(f)
