"""The committed openapi.yaml matches the app; settings come from the environment."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from cloudvision_vps.server.core.settings import Settings

REPO = Path(__file__).resolve().parents[2]


def test_openapi_yaml_matches_the_app():
    yaml = pytest.importorskip("yaml")
    from cloudvision_vps.server.openapi import openapi_yaml

    committed = yaml.safe_load((REPO / "openapi.yaml").read_text())
    current = yaml.safe_load(openapi_yaml())
    assert committed == current, (
        "openapi.yaml is out of date: run `python -m cloudvision_vps.server.openapi > openapi.yaml`")
    paths = current["paths"]
    for path in ("/v1/maps", "/v1/maps/{map_id}", "/v1/jobs/{job_id}",
                 "/v1/maps/{map_id}/localize", "/healthz", "/readyz", "/metrics"):
        assert path in paths, path
    assert "LocalizeRequest" in current["components"]["schemas"]
    assert "multipart/form-data" in paths["/v1/maps/{map_id}/localize"]["post"]["requestBody"][
        "content"]


def test_settings_from_env(monkeypatch, tmp_path):
    keys = {"k" * 20: "admin", "r" * 20: "robot"}
    monkeypatch.setenv("CLOUDVISION_API_KEYS", json.dumps(keys))
    monkeypatch.setenv("CLOUDVISION_MAX_INFLIGHT", "3")
    s = Settings()
    assert s.api_keys == keys and s.max_inflight == 3
    assert "k" * 20 not in repr(s)
    keyfile = tmp_path / "keys.json"
    keyfile.write_text(json.dumps({"s" * 20: "scout"}))
    monkeypatch.setenv("CLOUDVISION_API_KEYS_FILE", str(keyfile))
    assert Settings().api_keys["s" * 20] == "scout"


def test_unknown_keys(monkeypatch):
    from cloudvision_vps.server.core.settings import unknown_env_names

    with pytest.raises(ValidationError, match="max_inflght"):
        Settings(max_inflght=3)
    monkeypatch.setenv("CLOUDVISION_MAX_INFLGHT", "3")
    monkeypatch.setenv("CLOUDVISION_SHARED", "/x")
    assert unknown_env_names() == ["CLOUDVISION_MAX_INFLGHT"]


@pytest.mark.parametrize("env, value", [
    ("CLOUDVISION_API_KEYS", '{"short": "admin"}'),
    ("CLOUDVISION_API_KEYS", '{"%s": "root"}' % ("x" * 20)),
    ("CLOUDVISION_MAX_INFLIGHT", "0"),
])
def test_settings_refuse_bad_values(monkeypatch, env, value):
    monkeypatch.setenv(env, value)
    with pytest.raises(ValidationError):
        Settings()


def test_no_work_at_import():
    import subprocess
    import sys

    code = ("import sys, cloudvision_vps.server.app, cloudvision_vps.server.cli; "
            "bad = [m for m in ('cv2', 'onnxruntime', 'faiss', 'torch', 'open3d') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
