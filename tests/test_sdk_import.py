"""The robot SDK stays light: importing it (and its CLI module) loads no heavy library."""
from __future__ import annotations

import inspect
import subprocess
import sys

import cloudvision_vps.client as sdk

HEAVY = ("torch", "open3d", "faiss", "onnxruntime", "cv2", "fastapi", "scipy", "matplotlib",
         "starlette", "pydantic")


def test_sdk_import_is_light():
    code = (
        "import sys, cloudvision_vps.client, cloudvision_vps.client.cli\n"
        "from cloudvision_vps.client import Client, AsyncClient\n"
        f"heavy = sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"heavy modules imported by the SDK: {out.stdout.strip()}"


def test_all_is_honest():
    """Every name in __all__ exists, and every public class/function of the package is in it."""
    missing = [n for n in sdk.__all__ if not hasattr(sdk, n)]
    assert not missing, f"__all__ names that do not exist: {missing}"
    assert len(set(sdk.__all__)) == len(sdk.__all__), "duplicates in __all__"
    public = {
        n for n, v in vars(sdk).items()
        if not n.startswith("_") and not inspect.ismodule(v)
    }
    assert public <= set(sdk.__all__), f"public but not in __all__: {sorted(public - set(sdk.__all__))}"
    from cloudvision_vps.client import errors

    tree = [n for n, v in vars(errors).items()
            if inspect.isclass(v) and issubclass(v, sdk.CloudVisionError)]
    assert set(tree) <= set(sdk.__all__), "every SDK exception is exported"
