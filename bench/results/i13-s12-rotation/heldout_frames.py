"""Session record: the 39 held-out map frames (every 7th map frame that is not a database image, from index 3) with their ground truth -> /tmp/s12/heldout_map_frames.txt."""
import numpy as np
D = '/work/shared/data/tum-fr1-rpy/'
m = [l.split()[0] for l in open(D + 'map_frames.txt') if l.strip() and not l.startswith('#')]
db = {l.split()[0] for l in open(D + 'db_frames.txt') if l.strip() and not l.startswith('#')}
gt = {l.split()[0]: l.split()[1:] for l in open(D + 'groundtruth.txt') if l.strip() and not l.startswith('#')}
sel = [t for t in m if t not in db][3::7]   # every 7th of the map frames that are not database images
open('/tmp/s12/heldout_map_frames.txt', 'w').write("".join(f"{t} {' '.join(gt[t])}\n" for t in sel))
