"""The wheel carries what the product needs at run time (models, viewer, typing marker)."""
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_contains_models_and_viewer(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
         "-q", "-w", str(tmp_path)],
        check=True, capture_output=True, timeout=300,
    )
    (wheel,) = tmp_path.glob("cloudvision_vps-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    weights = {Path(n).name for n in names if n.startswith("cloudvision_vps/server/engine/weights/")}
    shipped = {p.name for p in (REPO / "server/engine/weights").glob("*.onnx")}
    assert shipped and shipped <= weights
    for needed in ("cloudvision_vps/server/viewer/index.html", "cloudvision_vps/client/py.typed",
                   "cloudvision_vps/client/__init__.py", "cloudvision_vps/server/engine/__init__.py",
                   "cloudvision_vps/mapstore/format/__init__.py"):
        assert needed in names
    # nothing but the namespace's own packages at the top level
    assert {n.split("/")[0] for n in names} <= {"cloudvision_vps", *{n.split("/")[0] for n in names
                                                               if ".dist-info" in n}}
