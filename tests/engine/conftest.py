import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import pytest


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """(dense_path, global_path): tiny ONNX models exported with torch for the tests."""
    from tiny_models import export_dense, export_global

    d = tmp_path_factory.mktemp("models")
    return export_dense(d / "dense.onnx"), export_global(d / "global.onnx")
