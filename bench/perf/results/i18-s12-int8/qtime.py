"""Session record: CPU per pass of each model at 480 x 360, 1 thread, and the outputs' agreement with the first."""
import sys, time, numpy as np, cv2, onnxruntime as ort
def sess(p):
    so = ort.SessionOptions(); so.intra_op_num_threads = 1; so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(p, so, providers=["CPUExecutionProvider"])
im = cv2.imread('/work/shared/data/tum-fr1-rpy/rgb/' + sorted(__import__('os').listdir('/work/shared/data/tum-fr1-rpy/rgb'))[500])[:, :, ::-1]
im = cv2.resize(im, (480, 360), interpolation=cv2.INTER_AREA)
x = np.ascontiguousarray(im.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
outs = {}
for p in sys.argv[1:]:
    s = sess(p); names = [o.name for o in s.get_outputs()]
    s.run(names, {'image': x})
    t = time.process_time(); n = 10
    for _ in range(n): o = s.run(names, {'image': x})
    print(p.split('/')[-1], f"{1e3 * (time.process_time() - t) / n:.1f} ms CPU per pass (480x360, 1 thread)")
    outs[p] = o
ps = list(outs)
for k, name in enumerate(names):
    a, b = outs[ps[0]][k], outs[ps[-1]][k]
    if name.startswith('features'):
        cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
        print(name, a.shape, 'cosine median', np.median(cos), 'p5', np.percentile(cos, 5))
    else:
        print(name, 'abs diff median', np.median(np.abs(a - b)), 'max', np.abs(a - b).max())
