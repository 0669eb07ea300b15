"""What can be checked of docker/ without a Docker engine: the compose file through the
compose CLI's own parser (``docker compose`` or ``docker-compose``), the nginx config through
``nginx -t``, the Prometheus config against the compose services, the Dockerfile's rules."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

DOCKER = Path(__file__).resolve().parents[2] / "docker"
SECRETS = {"POSTGRES_PASSWORD": "pw-for-config-test", "MINIO_ROOT_PASSWORD": "minio-pw-12345"}


def _compose_cli() -> list[str]:
    if shutil.which("docker"):
        ok = subprocess.run(["docker", "compose", "version"], capture_output=True)
        if ok.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.skip("no compose CLI (docker compose plugin or Debian's docker-compose)")


def _compose_config(tmp_path, env_extra: dict) -> subprocess.CompletedProcess:
    for name in ("compose.yaml", "nginx.conf", "prometheus.yml"):
        shutil.copy(DOCKER / name, tmp_path / name)
    (tmp_path / "api-keys.json").write_text("{}")
    env = {"PATH": "/usr/bin:/bin:/usr/local/bin", "HOME": str(tmp_path), **env_extra}
    return subprocess.run([*_compose_cli(), "-f", "compose.yaml", "--profile", "monitoring",
                           "config"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=60)


def test_compose_file_is_valid_and_wires_the_cloud_store(tmp_path):
    out = _compose_config(tmp_path, SECRETS)
    assert out.returncode == 0, out.stderr
    doc = yaml.safe_load(out.stdout)
    services = doc["services"]
    assert {"server-1", "server-2", "nginx", "postgres", "minio", "prometheus"} <= set(services)
    for name in ("server-1", "server-2"):
        env = services[name]["environment"]
        assert env["CLOUDVISION_STORE_BACKEND"] == "cloud"
        assert env["CLOUDVISION_DATABASE_URL"] == \
            "postgresql://cloudvision:pw-for-config-test@postgres:5432/cloudvision"
        assert env["CLOUDVISION_S3_ENDPOINT_URL"] == "http://minio:9000"
        assert env["AWS_SECRET_ACCESS_KEY"] == SECRETS["MINIO_ROOT_PASSWORD"]
        assert set(services[name]["depends_on"]) == {"postgres", "minio"}
    assert services["server-1"]["volumes"] != services["server-2"]["volumes"]  # own caches


def test_compose_refuses_to_start_without_secrets(tmp_path):
    out = _compose_config(tmp_path, {"MINIO_ROOT_PASSWORD": "x" * 12})
    assert out.returncode != 0 and "POSTGRES_PASSWORD" in out.stderr + out.stdout


def test_nginx_config_passes_nginx_t(tmp_path):
    nginx = shutil.which("nginx") or (Path("/usr/sbin/nginx") if Path("/usr/sbin/nginx").exists()
                                      else None)
    if not nginx:
        pytest.skip("nginx not installed (scripts/services.sh install)")
    conf = (DOCKER / "nginx.conf").read_text()
    # the compose service names do not resolve here: point them at loopback for the check
    conf = re.sub(r"server server-(\d):8000", r"server 127.0.0.\1:8000", conf)
    conf = conf.replace("pid /tmp/nginx.pid", f"pid {tmp_path}/nginx.pid")
    conf = conf.replace("/tmp/nginx-", f"{tmp_path}/nginx-")
    (tmp_path / "nginx.conf").write_text(conf)
    out = subprocess.run([str(nginx), "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"),
                          "-e", str(tmp_path / "error.log")],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert "syntax is ok" in out.stderr


def test_prometheus_scrapes_every_replica():
    prom = yaml.safe_load((DOCKER / "prometheus.yml").read_text())
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    replicas = {n for n, s in compose["services"].items() if s.get("image") == "cloudvision:latest"}
    targets = {t for job in prom["scrape_configs"] for sc in job["static_configs"]
               for t in sc["targets"]}
    assert targets == {f"{r}:8000" for r in replicas} and len(replicas) >= 2


def test_dockerfile_rules():
    text = (DOCKER / "Dockerfile").read_text()
    users = re.findall(r"^USER\s+(\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0"), "the server must not run as root"
    assert re.search(r"^HEALTHCHECK .*\n?.*/healthz", text, re.M)
    assert '".[server,cloud]"' in text, "the image needs the cloud store's packages"
    assert not re.search(r"pip install[^\n]*torch", text), "no torch in the serving image"
