"""Property-based test of ``POST /v1/maps/{id}/localize`` (issue #17): hypothesis generates the
*multipart* request (the image bytes and the request JSON, which a schema fuzzer cannot see
inside) and every answer must keep the contract: never a 5xx, an error is the JSON error body
with the request's id, a 200 is a valid LocalizeResponse.

In-process (``AsgiDriver``: the real app, validation and decoding, no HTTP client) with the fake
engine, which scales the camera to feature maps as the real one does.
``LOCALIZE_PROPERTY_CASES`` sets the number of cases (default 10,000). A third of the cases
are valid requests (so the property also covers the engine path), the rest mutate them.
"""
from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cloudvision_vps.geometry import PARAM_NAMES
from cloudvision_vps.server.api.schemas import LocalizeResponse
from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.core.settings import Settings

from .asgi_driver import AsgiDriver, multipart
from .fakes import API_KEYS, KEYS, FakeEngine

CASES = int(os.environ.get("LOCALIZE_PROPERTY_CASES", "10000"))
DOCUMENTED = {400, 404, 408, 409, 413, 415, 422, 503}
ROBOT = {"Authorization": f"Bearer {KEYS['robot']}"}
MODELS = sorted(PARAM_NAMES)


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    from .fakes import make_archive

    root = tmp_path_factory.mktemp("property")
    s = Settings(store_dir=root / "store", api_keys=API_KEYS, max_image_bytes=100_000,
                 max_inflight=4, localize_workers=1, max_image_pixels=200_000,
                 tarpit_delay_s=0)  # thousands of invalid cases from one client: no tarpit
    d = AsgiDriver(create_app(s, engine_factory=lambda _: FakeEngine())).start()
    archive = make_archive(root / "archives")
    r = d.request("POST", "/v1/maps?name=p", {**{"Authorization": f"Bearer {KEYS['scout']}"},
                                              "Content-Type": "application/zip"},
                  archive.read_bytes())
    assert r.status == 202, r.body
    job_id, map_id = r.json()["job"]["job_id"], r.json()["map_id"]
    t0 = time.monotonic()
    while d.request("GET", f"/v1/jobs/{job_id}", ROBOT).json()["state"] not in (
            "succeeded", "failed"):
        assert time.monotonic() - t0 < 30
        time.sleep(0.02)
    d.map_id = map_id
    d.stats = {"cases": 0, "statuses": {}}
    yield d
    d.stop()


# ------------------------------------------------------------------------ numbers and JSON
nasty_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-310, 2.2250738585072014e-308, 1e308, -1e308,
                     0.5, 1.0, 1e-12, 1e12]),
)
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), nasty_floats,
                         st.text(max_size=12))
json_values = st.recursive(json_scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)),
    max_leaves=12)
maybe_number = st.one_of(nasty_floats, st.integers(-10, 10**6), json_scalars)


@st.composite
def sizes(draw, valid: bool = False):
    """Image sizes, tiny and elongated ones included (kept under the pixel limit)."""
    if valid:
        return draw(st.tuples(st.integers(16, 96), st.integers(16, 96)))
    return draw(st.one_of(
        st.tuples(st.integers(1, 96), st.integers(1, 96)),
        st.tuples(st.integers(1, 640), st.integers(1, 24)),
        st.tuples(st.integers(1, 24), st.integers(1, 640)),
        st.sampled_from([(16, 16), (64, 48), (320, 16), (15, 300), (17, 340), (641, 20)]),
    ))


@st.composite
def cameras(draw, w: int, h: int, valid: bool = False):
    """A camera for a w x h image: plausible, perturbed, or made of anything."""
    model = draw(st.sampled_from(MODELS) if valid else
                 st.one_of(st.sampled_from(MODELS), st.text(max_size=10)))
    n = len(PARAM_NAMES.get(model, ("f", "cx", "cy")))
    side = max(w, h)
    good_f = st.floats(0.3 * side, 3 * side)
    f = draw(good_f if valid else st.one_of(good_f, nasty_floats))
    core = [f, (w - 1) / 2, (h - 1) / 2] if PARAM_NAMES.get(model, ("f",))[0] == "f" else \
        [f, f * draw(st.floats(0.5, 2.0)), (w - 1) / 2, (h - 1) / 2]
    small = st.floats(-0.3, 0.3)
    dist = draw(st.lists(small if valid else st.one_of(small, nasty_floats), min_size=n,
                         max_size=n))
    params = (core + dist)[:n]
    if valid:
        return {"model": model, "width": w, "height": h, "params": params}
    if draw(st.booleans()):  # replace a few entries by anything, or change the count
        params = draw(st.lists(maybe_number, max_size=17)) if draw(st.booleans()) else [
            draw(maybe_number) if draw(st.integers(0, 3)) == 0 else p for p in params]
    cam = {"model": model, "width": w, "height": h, "params": params}
    if draw(st.integers(0, 4)) == 0:
        cam[draw(st.sampled_from(["width", "height"]))] = draw(maybe_number)
    if draw(st.integers(0, 9)) == 0:
        cam[draw(st.text(max_size=8))] = draw(json_values)
    return cam


@st.composite
def priors(draw, valid: bool = False):
    if valid:
        return {"translation": draw(st.lists(st.floats(-100, 100), min_size=3, max_size=3)),
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8},
                "sigma_translation_m": draw(st.floats(0.01, 10)),
                "sigma_rotation_deg": draw(st.floats(0.1, 90))}
    q = draw(st.lists(st.one_of(st.floats(-1, 1), nasty_floats), min_size=4, max_size=4))
    prior = {"translation": draw(st.lists(st.one_of(st.floats(-100, 100), nasty_floats),
                                          min_size=2, max_size=4)),
             "rotation": dict(zip("xyzw", q)),
             "sigma_translation_m": draw(st.one_of(st.floats(0.01, 10), nasty_floats)),
             "sigma_rotation_deg": draw(st.one_of(st.floats(0.1, 90), nasty_floats))}
    if draw(st.booleans()):
        prior["rotation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    return prior


@st.composite
def request_texts(draw, w: int, h: int, valid: bool = False) -> bytes:
    kind = draw(st.integers(3, 9) if valid else st.integers(0, 9))
    if kind == 0:  # anything at all
        return draw(st.one_of(st.binary(max_size=64), st.text(max_size=64).map(
            lambda t: t.encode("utf-8", "surrogatepass"))))
    if kind == 1:  # any JSON document
        return json.dumps(draw(json_values)).encode()
    if kind == 2:  # deep nesting, inside a valid request or alone
        depth = draw(st.integers(2, 5000))
        deep = draw(st.sampled_from("[{")) * depth if draw(st.booleans()) else "[" * depth
        return ('{"camera": %s, "x": %s}' % (json.dumps(draw(cameras(w, h))), deep)).encode()
    doc = {"camera": draw(cameras(w, h, valid))}
    if draw(st.booleans()):
        good_t = st.floats(0, 2e9)
        doc["timestamp"] = draw(good_t if valid else st.one_of(good_t, maybe_number))
    if draw(st.integers(0, 3)) == 0:
        doc["prior"] = draw(priors(valid) if valid else st.one_of(priors(), json_values))
    if draw(st.integers(0, 3)) == 0:
        good_k = st.fixed_dictionaries({"top_k": st.integers(1, 50)})
        doc["options"] = draw(good_k if valid else st.one_of(
            st.fixed_dictionaries({"top_k": maybe_number}), json_values))
    text = json.dumps(doc, allow_nan=True)
    if not valid and draw(st.integers(0, 9)) == 0:  # a damaged text
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(st.text(max_size=4))
    return text.encode("utf-8", "surrogatepass")


# ------------------------------------------------------------------------ images
def _encode(img: np.ndarray, ext: str, quality: int = 90) -> bytes:
    import cv2

    args = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, img, args)
    assert ok
    return buf.tobytes()


@st.composite
def images(draw, w: int, h: int, valid: bool = False) -> bytes:
    kind = draw(st.sampled_from([1, 2, 6, 7]) if valid else st.integers(0, 7))
    if kind == 0:
        return draw(st.binary(max_size=300))
    seed = draw(st.integers(0, 2**16))
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    if draw(st.booleans()):
        img[:] = img[:1, :1]  # flat: compresses well, also black
    data = _encode(img, ".jpg" if kind in (1, 2) else ".png")
    if kind == 3:  # truncated
        data = data[:draw(st.integers(0, len(data)))]
    elif kind == 4:  # one byte flipped
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    elif kind == 5 and data[:4] == b"\x89PNG":  # the IHDR size rewritten (bombs, zeros)
        dims = draw(st.sampled_from([0, 1, 16, 70000, 2**31 - 1, 2**32 - 1]))
        data = data[:16] + dims.to_bytes(4, "big") + data[20:]
    return data


@st.composite
def localize_requests(draw):
    valid = draw(st.integers(0, 2)) == 0
    w, h = draw(sizes(valid))
    cw, ch = (w, h) if valid or draw(st.integers(0, 5)) else draw(sizes())  # != the image
    image = draw(images(w, h, valid))
    request = draw(request_texts(cw, ch, valid))
    parts = [("image", draw(st.sampled_from(["q.png", "q.jpg", "x", ""])),
              draw(st.sampled_from(["image/png", "image/jpeg", "application/octet-stream",
                                    None])), image),
             ("request", draw(st.sampled_from([None, "r.json"])),
              draw(st.sampled_from([None, "application/json"])), request)]
    shape = draw(st.integers(4, 15) if valid else st.integers(0, 15))
    if shape == 0:
        parts = parts[:1]
    elif shape == 1:
        parts = parts[1:]
    elif shape == 2:
        parts = parts[::-1]
    elif shape == 3:
        parts = parts + [("extra", None, None, b"x")]
    body, ctype = multipart(parts)
    framing = 0 if valid else draw(st.integers(0, 24))
    if framing == 1:  # the body cut anywhere (the client went away, or lies)
        body = body[:draw(st.integers(0, len(body)))]
    elif framing == 2:  # a part header damaged
        body = body.replace(b"Content-Disposition", draw(st.sampled_from(
            [b"Content-Dispositio", b"X", b"Content-Disposition: form-data; name=\"x"])), 1)
    elif framing == 3:
        ctype = draw(st.sampled_from(["multipart/form-data", "text/plain", "application/json",
                                      "multipart/form-data; boundary=other", ""]))
    return body, ctype


# ------------------------------------------------------------------------ the property
def check_answer(r, sent_rid: str) -> None:
    assert r.status < 500, (r.status, r.body[:300])
    assert r.headers.get("x-request-id") == sent_rid
    if r.status >= 400:
        assert r.status in DOCUMENTED, (r.status, r.body[:300])
        assert r.headers.get("content-type", "").startswith("application/json")
        body = r.json()
        assert set(body) == {"error"}, body
        err = body["error"]
        assert set(err) == {"code", "message", "request_id"}, err
        assert isinstance(err["code"], str) and err["code"] and err["message"]
        assert err["request_id"] == sent_rid
        if r.status == 503:
            assert r.headers.get("retry-after")
    else:
        assert r.status == 200, r.status
        out = LocalizeResponse.model_validate(r.json())
        assert out.status in ("localized", "not_localized") and out.request_id == sent_rid
        assert all(math.isfinite(v) for v in out.timings_ms.values())


@pytest.mark.slow
@pytest.mark.timeout(2400)  # a hang guard: 10,000 cases took 16.6 min at load average 24
def test_localize_never_500_and_keeps_the_error_contract(driver):
    count = {"n": 0}

    @settings(max_examples=CASES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(request=localize_requests())
    def one(request):
        count["n"] += 1
        body, ctype = request
        rid = f"prop-{count['n']}"
        r = driver.request("POST", f"/v1/maps/{driver.map_id}/localize",
                           {**ROBOT, "Content-Type": ctype, "X-Request-ID": rid}, body)
        driver.stats["statuses"][r.status] = driver.stats["statuses"].get(r.status, 0) + 1
        check_answer(r, rid)

    one()
    driver.stats["cases"] = count["n"]
    statuses = driver.stats["statuses"]
    print(f"property cases: {count['n']}, statuses: {dict(sorted(statuses.items()))}")
    assert count["n"] >= CASES
    # the generator reaches the engine and the validation of each part, not only one 4xx
    assert statuses.get(200, 0) > CASES // 50 and statuses.get(422, 0) > CASES // 10, statuses
