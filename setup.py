"""Package layout: the repository's top-level folders are subpackages of one namespace.

    geometry/          -> cloudvision_vps.geometry    Pose, Camera (the bottom layer)
    client/            -> cloudvision_vps.client      robot SDK (numpy + httpx only)
    mapstore/          -> cloudvision_vps.mapstore    map format v1, storage backends, map building
    server/            -> cloudvision_vps.server      FastAPI app and the localization engine
    tools/world|models|evaluation -> cloudvision_vps.world|models|evaluation
    cloudvision_vps/   -> cloudvision_vps             the CLI and the demo (the top layer)

Every folder below a root that holds an ``__init__.py`` becomes a package, so adding a
subpackage needs no edit here. Metadata lives in pyproject.toml.
"""
from pathlib import Path

from setuptools import setup

# import name -> folder, bottom layer first (docs/ARCHITECTURE.md has the diagram)
ROOTS = {
    "cloudvision_vps": "cloudvision_vps",                 # top: the CLI and the demo
    "cloudvision_vps.geometry": "geometry",               # bottom: Pose, Camera (numpy only)
    "cloudvision_vps.client": "client",                   # robot SDK
    "cloudvision_vps.mapstore": "mapstore",               # map format, storage, map building
    "cloudvision_vps.server": "server",                   # service and localization engine
    "cloudvision_vps.world": "tools/world",               # tools: synthetic world,
    "cloudvision_vps.models": "tools/models",             #   model building and converters,
    "cloudvision_vps.evaluation": "tools/evaluation",     #   the benchmark
}
HERE = Path(__file__).resolve().parent


def find_packages() -> list[str]:
    names = []
    for name, root in ROOTS.items():
        for init in sorted((HERE / root).rglob("__init__.py")):
            rel = init.parent.relative_to(HERE / root)
            names.append(".".join([name, *rel.parts]) if rel.parts else name)
    return names


setup(
    packages=find_packages(),
    package_dir=ROOTS,
    package_data={"": ["*.onnx", "weights/*.onnx", "*.json", "*.html", "*.js", "*.css", "*.npz", "py.typed"]},
    include_package_data=True,
)
