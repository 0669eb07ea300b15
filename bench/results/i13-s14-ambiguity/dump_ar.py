"""bench/calibrate_dump.py with pipeline.ALIGN_REFERENCES from $CV_AR and the verdict's ratio test
switched off (unless $CV_AMB is set), so that the replay can apply it offline."""
import os, sys, runpy
from pathlib import Path
BENCH = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(BENCH))
from cloudvision_vps.server.engine import pipeline
pipeline.ALIGN_REFERENCES = int(os.environ.get("CV_AR", "2"))
from cloudvision_vps.server.engine import verify
if hasattr(verify, "AMBIGUOUS_SUPPORT") and not os.environ.get("CV_AMB"):
    verify.AMBIGUOUS_SUPPORT = verify.AMBIGUOUS_INLIERS = 1e9  # the verdict before the ratio test
sys.argv = ["calibrate_dump.py"] + sys.argv[1:]
runpy.run_path(str(BENCH / "calibrate_dump.py"), run_name="__main__")
