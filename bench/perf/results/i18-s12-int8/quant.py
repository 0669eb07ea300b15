"""Session record (python quant.py OUT.onnx [minmax|entropy|percentile]): static int8 quantization (QDQ, per-channel weights) of the dense model; calibration images:
the TUM map frames (never queries) + synthetic training-world frames, at the engine's 480 px."""
import sys, glob, time, numpy as np, cv2
import onnxruntime as ort
from onnxruntime.quantization import quantize_static, CalibrationDataReader, QuantFormat, QuantType, CalibrationMethod
from onnxruntime.quantization.shape_inference import quant_pre_process
src = '/work/main/server/engine/weights/dense_unet_lite_v1.onnx'
out = sys.argv[1]; method = sys.argv[2] if len(sys.argv) > 2 else 'minmax'
maps = [l.split()[0] for l in open('/work/shared/data/tum-fr1-rpy/map_frames.txt') if l.strip() and not l.startswith('#')]
files = []
rgb = {l.split()[0]: l.split()[1] for l in open('/work/shared/data/tum-fr1-rpy/rgb.txt') if l.strip() and not l.startswith('#')}
for t in maps[::12]:
    if t in rgb: files.append('/work/shared/data/tum-fr1-rpy/' + rgb[t])
files += sorted(glob.glob('/tmp/h6/office/scout/**/*.png', recursive=True))[::40][:15]
print(len(files), 'calibration images')
def prep(f):
    im = cv2.imread(f)[:, :, ::-1]
    h, w = im.shape[:2]; s = 480 / max(h, w)
    im = cv2.resize(im, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(im.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
class R(CalibrationDataReader):
    def __init__(self): self.it = iter([{'image': prep(f)} for f in files])
    def get_next(self): return next(self.it, None)
quant_pre_process(src, '/tmp/s12/q/pre.onnx')
quantize_static('/tmp/s12/q/pre.onnx', out, R(), quant_format=QuantFormat.QDQ, per_channel=True,
                activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                calibrate_method={'minmax': CalibrationMethod.MinMax, 'entropy': CalibrationMethod.Entropy, 'percentile': CalibrationMethod.Percentile}[method])
