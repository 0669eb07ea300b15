"""The browser viewer: its routes in-process, then the page in headless Chromium."""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from cloudvision_vps.localserver import free_port, start_process, stop_process
from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.core.settings import Settings
from cloudvision_vps.server.viewer import router
from server.fakes import API_KEYS, KEYS, FakeEngine

from .conftest import auth

HERE = Path(__file__).resolve().parent
ARTIFACTS = Path(os.environ.get("CLOUDVISION_TEST_ARTIFACTS", HERE.parents[1] / "out" / "tests"))
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=1400,900"]


def _upload_and_wait(client, archive) -> str:
    r = client.post("/v1/maps", params={"name": "toy"}, content=archive.read_bytes(),
                    headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    assert r.status_code == 202, r.text
    job_id = r.json()["job"]["job_id"]
    for _ in range(200):
        job = client.get(f"/v1/jobs/{job_id}", headers=auth("robot")).json()
        if job["state"] in ("succeeded", "failed"):
            break
        time.sleep(0.05)
    assert job["state"] == "succeeded", job
    return r.json()["map_id"]


@pytest.fixture
def viewer_client(tmp_path):
    settings = Settings(store_dir=tmp_path / "store", api_keys=API_KEYS)
    app = create_app(settings, engine_factory=lambda s: FakeEngine())
    app.include_router(router)
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def test_page_and_files_are_served_without_external_resources(viewer_client):
    r = viewer_client.get("/viewer", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/viewer/"
    page = viewer_client.get("/viewer/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in page.headers["content-security-policy"]
    for name, kind in (("viewer.js", "text/javascript"), ("viewer.css", "text/css")):
        r = viewer_client.get(f"/viewer/static/{name}")
        assert r.status_code == 200 and r.headers["content-type"].startswith(kind)
        assert "http://" not in r.text and "https://" not in r.text
    assert "http://" not in page.text and "https://" not in page.text
    assert viewer_client.get("/viewer/static/..%2Froutes.py").status_code == 404
    assert viewer_client.get("/viewer/static/bev.py").status_code == 404


def test_bev_endpoint(viewer_client, toy_archive):
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    map_id = _upload_and_wait(viewer_client, toy_archive)
    url = f"/viewer/api/maps/{map_id}/bev"
    assert viewer_client.get(url).status_code == 401
    assert viewer_client.get("/viewer/api/maps/nope/bev", headers=auth("robot")).status_code \
        == 404
    assert viewer_client.get(url, params={"max_points": 0},
                             headers=auth("robot")).status_code == 422
    r = viewer_client.get(url, params={"max_points": 50}, headers=auth("robot"))
    assert r.status_code == 200, r.text
    doc = r.json()
    toy = make_toy_map(num_points=400, num_images=6)
    assert doc["map_id"] == map_id and doc["num_points"] == 400
    pts = np.array(doc["points"])
    assert pts.shape == (50, 3) and len(doc["colors"]) == 50
    # a subset of the real points (to the mm), spread over the whole map
    d = np.linalg.norm(pts[:, None] - toy.points[None].astype(np.float64), axis=2).min(1)
    assert d.max() < 1e-3
    np.testing.assert_allclose(doc["bounds"]["min"], toy.points.min(0), atol=1e-5)
    assert [c["name"] for c in doc["cameras"]] == [im.name for im in toy.images]
    for cam, im in zip(doc["cameras"], toy.images):
        np.testing.assert_allclose(cam["T_map_cam"]["translation"], im.T_map_cam.t, atol=1e-9)
        q = cam["T_map_cam"]["rotation"]
        np.testing.assert_allclose([q["x"], q["y"], q["z"], q["w"]], im.T_map_cam.quat_xyzw())
        assert cam["camera"]["width"] == im.camera.width
    full = viewer_client.get(url, params={"max_points": 5000}, headers=auth("robot")).json()
    assert len(full["points"]) == 400


def _chromedriver() -> tuple[str, str]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not chromium or not driver:
        pytest.skip("chromium and chromedriver not installed (scripts/services.sh install)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.skip("selenium not installed (pip install selenium)")
    return chromium, driver


@pytest.mark.timeout(120)
def test_viewer_in_headless_chromium(tmp_path, toy_archive):
    chromium, driver_path = _chromedriver()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    port = free_port()
    env = {**os.environ, "CLOUDVISION_STORE_DIR": str(tmp_path / "store"),
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "OMP_NUM_THREADS": "1"}
    base = f"http://127.0.0.1:{port}"
    server = start_process([sys.executable, str(HERE / "serve_viewer.py"), str(port)], base,
                           tmp_path / "server.log", 30, interval_s=0.1, env=env)
    driver = None
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            map_id = _upload_and_wait(c, toy_archive)
        from cloudvision_vps.mapstore.format.synthetic import make_toy_map

        im = make_toy_map(num_points=400, num_images=6).images[0]
        query = tmp_path / "query.png"
        query.write_bytes(im.data)

        options = webdriver.ChromeOptions()
        options.binary_location = chromium
        for flag in CHROMIUM_FLAGS + [f"--user-data-dir={tmp_path / 'chromium-profile'}"]:
            options.add_argument(flag)
        driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
        driver.set_page_load_timeout(30)
        wait = WebDriverWait(driver, 20)
        driver.get(f"{base}/viewer/")
        driver.find_element(By.ID, "key").send_keys(KEYS["robot"])
        driver.find_element(By.ID, "load").click()
        item = wait.until(lambda d: d.find_element(By.CSS_SELECTOR, f'#maps li[data-map-id="{map_id}"]'))
        assert "ready" in item.text
        item.click()
        wait.until(lambda d: "cameras" in d.find_element(By.ID, "bev-title").text)
        assert "400 points, 6 cameras" in driver.find_element(By.ID, "bev-title").text
        driver.find_element(By.ID, "file").send_keys(str(query))
        params = driver.find_element(By.ID, "params")
        wait.until(lambda d: params.get_attribute("value"))
        params.clear()
        params.send_keys(", ".join(f"{p:.4f}" for p in im.camera.params))
        wait.until(lambda d: d.find_element(By.ID, "localize").is_enabled())
        driver.find_element(By.ID, "localize").click()
        wait.until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-localized"))
        assert driver.find_element(By.TAG_NAME, "body").get_attribute("data-localized") \
            == "localized"
        result = json.loads(driver.find_element(By.ID, "result").text)
        np.testing.assert_allclose(result["T_map_cam"]["translation"], im.T_map_cam.t, atol=1e-6)
        reprojected = int(driver.find_element(By.ID, "overlay").get_attribute("data-reprojected"))
        assert reprojected > 50, reprojected  # the camera sees most of the toy box
        # the BEV canvas is drawn: points and poses, not a blank background
        filled = driver.execute_script(
            "const c = document.getElementById('bev'); const d = c.getContext('2d')"
            ".getImageData(0, 0, c.width, c.height).data; let n = 0;"
            "for (let i = 0; i < d.length; i += 4) if (d[i] + d[i+1] + d[i+2] > 120) n++; return n;")
        assert filled > 500, filled
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "viewer.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
    finally:
        if driver is not None:
            driver.quit()
        stop_process(server)
