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


def _base_closure(requires: list[str]) -> set[str]:
    """Distribution names needed by ``requires`` (no extras), recursively, from this
    environment's installed metadata."""
    import importlib.metadata as md

    from packaging.requirements import Requirement

    todo, seen = [Requirement(r) for r in requires], set()
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = req.name.lower().replace("_", "-")
        if name in seen:
            continue
        seen.add(name)
        todo.extend(Requirement(r) for r in (md.distribution(name).requires or []))
    return seen


@pytest.mark.slow
def test_robot_install_in_a_fresh_venv(tmp_path):
    """The robot-only install (base dependencies, no extras) in a fresh virtual environment:
    the SDK imports, encodes a JPEG query, and the command answers --version and --help.

    Offline by construction: the wheel is built from the repository; the fresh venv (no
    system site-packages) sees only the base dependencies' closure, read from the wheel's
    metadata and linked from this environment's site-packages (a .pth folder), so nothing
    the metadata does not declare can be imported. ``pip check`` then proves the closure
    satisfies the wheel's requirements."""
    import email
    import importlib.metadata as md
    import os

    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(wheels)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("cloudvision_vps-*.whl")
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        requires = email.message_from_bytes(z.read(meta)).get_all("Requires-Dist") or []
    base = _base_closure(requires)
    assert {"numpy", "httpx", "pillow"} <= base and not base & {"fastapi", "opencv-python-headless",
                                                                "onnxruntime", "torch"}
    venv = tmp_path / "robot"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    deps = tmp_path / "deps"
    deps.mkdir()
    for name in base:  # the closure's files, linked (dist-info included, for pip check)
        dist = md.distribution(name)
        for top in {Path(str(f)).parts[0] for f in dist.files or []}:
            src = Path(dist.locate_file(top))
            if src.exists() and not (deps / top).exists() and top != "..":
                os.symlink(src, deps / top)
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "robot-deps.pth").write_text(f"{deps}\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                    "--no-index", "-q", str(wheel)], check=True, capture_output=True, timeout=300)
    check = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "check"],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    code = (
        "import sys, numpy as np\n"
        "import cloudvision_vps.client as sdk, cloudvision_vps.client.cli\n"
        "assert 'site-packages' in sdk.__file__, sdk.__file__  # the wheel, not the checkout\n"
        "name, data, ctype = sdk.imaging.encode_image(np.zeros((48, 64, 3), np.uint8))\n"
        "assert ctype == 'image/jpeg' and data[:2] == b'\\xff\\xd8'\n"
        "sdk.Client('http://127.0.0.1:9', 'key').close()\n"
        "heavy = {'fastapi', 'cv2', 'onnxruntime', 'torch', 'scipy', 'uvicorn'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path)}
    run = subprocess.run([str(py), "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    cli = venv / "bin" / "cloudvision"
    out = subprocess.run([str(cli), "--version"], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("cloudvision "), out.stderr
    out = subprocess.run([str(cli), "--help"], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=60)
    assert out.returncode == 0 and "localize" in out.stdout, out.stderr
    # commands of an extra that is not installed: one line naming the extra, exit 1
    for argv, extra in ((["serve"], "server"), (["world", "generate", "--out", "w"], "mapping"),
                        (["store", "check", "--store", "."], "server")):
        out = subprocess.run([str(cli), *argv], capture_output=True, text=True, env=env,
                             cwd=tmp_path, timeout=60)
        assert out.returncode == 1 and "Traceback" not in out.stderr, (argv, out.stderr)
        assert f"cloudvision-vps[{extra}]" in out.stderr, (argv, out.stderr)
        assert len(out.stderr.strip().splitlines()) == 1, (argv, out.stderr)
