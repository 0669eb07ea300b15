"""Package layout: the repository's top-level folders are subpackages of one namespace.

    cloudvision/ -> cloudvision            geometry core, synthetic world, CLI, evaluation
    client/      -> cloudvision.client     robot SDK (numpy + httpx only)
    mapstore/    -> cloudvision.mapstore   map format v1, storage backends, map building
    server/      -> cloudvision.server     FastAPI app and the localization engine

Every folder below a root that holds an ``__init__.py`` becomes a package, so adding a
subpackage needs no edit here. Metadata lives in pyproject.toml.
"""
from pathlib import Path

from setuptools import setup

ROOTS = {
    "cloudvision": "cloudvision",
    "cloudvision.client": "client",
    "cloudvision.mapstore": "mapstore",
    "cloudvision.server": "server",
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
