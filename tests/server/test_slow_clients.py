"""Slow and heavy clients cannot starve the others (issue #17.2/3): a stalled body is cut
(408) and holds no slot, refusals happen before the body is read, decode memory and the wait
for a worker are bounded. Correctness only; how fast is measured by bench/reliability.py."""
from __future__ import annotations

import asyncio
import threading
import time

import pytest

from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.core.settings import Settings

from .asgi_driver import AsgiDriver, multipart
from .fakes import API_KEYS, CAMERA, KEYS, FakeEngine, make_archive, query_image

ROBOT = {"Authorization": f"Bearer {KEYS['robot']}"}


def _driver(tmp_path, engine, **overrides) -> AsgiDriver:
    s = Settings(store_dir=tmp_path / "store", api_keys=API_KEYS, localize_workers=1,
                 **{"max_inflight": 2, "localize_body_timeout_s": 1.0,
                    "localize_min_body_rate": 1000, **overrides})
    d = AsgiDriver(create_app(s, engine_factory=lambda _: engine)).start()
    archive = make_archive(tmp_path / "archives")
    r = d.request("POST", "/v1/maps", {"Authorization": f"Bearer {KEYS['scout']}",
                                       "Content-Type": "application/zip"}, archive.read_bytes())
    job_id = r.json()["job"]["job_id"]
    t0 = time.monotonic()
    while d.request("GET", f"/v1/jobs/{job_id}", ROBOT).json()["state"] != "succeeded":
        assert time.monotonic() - t0 < 30
        time.sleep(0.02)
    d.map_id = r.json()["map_id"]
    return d


def _query() -> tuple[bytes, dict]:
    body, ctype = multipart([("image", "q.png", "image/png", query_image()),
                             ("request", None, None,
                              ('{"camera": %s}' % __import__("json").dumps(CAMERA.to_dict()))
                              .encode())])
    return body, {**ROBOT, "Content-Type": ctype}


def _code(answer) -> str:
    return answer.json()["error"]["code"]


def test_stalled_bodies_are_cut_and_hold_no_slot(tmp_path, monkeypatch):
    from cloudvision_vps.server.core.middleware import AdmissionMiddleware

    monkeypatch.setattr(AdmissionMiddleware, "YOUNG_S", 0.05)
    engine = FakeEngine()
    d = _driver(tmp_path, engine, max_pending=16, localize_body_timeout_s=3.0)
    body, headers = _query()
    url = f"/v1/maps/{d.map_id}/localize"

    async def scenario():
        stalled = []
        for _ in range(6):  # more stalled bodies than the 2 slots
            stalled.append(asyncio.ensure_future(d.arequest("POST", url, headers, body,
                                                            chunk=100, stall_after=1)))
            await asyncio.sleep(0.1)  # each is no longer 'young' when the next arrives
        normal = await d.arequest("POST", url, headers, body)
        return normal, await asyncio.gather(*stalled)

    try:
        normal, stalled = d.run(scenario())
        assert normal.status == 200, normal.body  # six bodies stalled, no slot taken
        for r in stalled:
            assert r.status == 408 and _code(r) == "request_timeout", r.body
            assert r.headers.get("connection") == "close"
        assert d.app.state.services.limiter.current == 0
    finally:
        d.stop()


def test_a_burst_is_refused_at_the_door_not_after_its_body(tmp_path):
    gate = threading.Event()
    engine = FakeEngine(gate=gate)
    d = _driver(tmp_path, engine, max_pending=16, localize_body_timeout_s=2.0)
    body, headers = _query()
    url = f"/v1/maps/{d.map_id}/localize"

    async def scenario():
        busy = asyncio.ensure_future(d.arequest("POST", url, headers, body))
        while not engine.calls:  # one of the 2 slots held
            await asyncio.sleep(0.01)
        arriving = asyncio.ensure_future(d.arequest("POST", url, headers, body, chunk=100,
                                                    stall_after=1))
        await asyncio.sleep(0.05)  # admitted, its body arriving: the other slot spoken for
        read: list[int] = []
        refused = await d.arequest("POST", url, headers, body, received=read)
        gate.set()
        return refused, read, await busy, await arriving

    try:
        refused, read, busy, arriving = d.run(scenario())
        assert refused.status == 503 and _code(refused) == "overloaded" and read == []
        assert busy.status == 200 and arriving.status == 408
    finally:
        d.stop()


def test_admission_refuses_before_reading_the_body(tmp_path):
    d = _driver(tmp_path, FakeEngine(), max_pending=2, localize_body_timeout_s=2.0)
    body, headers = _query()
    url = f"/v1/maps/{d.map_id}/localize"

    async def scenario():
        stalled = [asyncio.ensure_future(d.arequest("POST", url, headers, body, chunk=100,
                                                    stall_after=1)) for _ in range(2)]
        await asyncio.sleep(0.05)
        read: list[int] = []
        refused = await d.arequest("POST", url, headers, body, received=read)
        unauthenticated = await d.arequest("POST", url, {"Content-Type": "text/plain"}, b"x")
        await asyncio.gather(*stalled)
        return refused, read, unauthenticated

    try:
        refused, read, unauthenticated = d.run(scenario())
        assert refused.status == 503 and _code(refused) == "overloaded", refused.body
        assert refused.headers["retry-after"] == "1" and read == []  # no byte was read
        assert refused.headers["connection"] == "close"
        assert refused.json()["error"]["request_id"] == refused.headers["x-request-id"]
        assert unauthenticated.status == 503  # before auth: a refusal costs nothing
        assert d.request("POST", url, headers, body).status == 200  # once they are gone
    finally:
        d.stop()


@pytest.mark.parametrize("limit, what", [("decode_memory_bytes", "decoded"),
                                         ("localize_queue_timeout_s", "waited")])
def test_decode_memory_and_worker_wait_are_bounded(tmp_path, limit, what):
    gate = threading.Event()
    engine = FakeEngine(gate=gate)
    value = 50_000 if limit == "decode_memory_bytes" else 0.05  # one 64x48 image: 43 kB
    d = _driver(tmp_path, engine, **{limit: value})
    body, headers = _query()
    url = f"/v1/maps/{d.map_id}/localize"

    async def scenario():
        first = asyncio.ensure_future(d.arequest("POST", url, headers, body))
        while not engine.calls:  # the first holds the worker (and its decode memory)
            await asyncio.sleep(0.01)
        second = asyncio.ensure_future(d.arequest("POST", url, headers, body))
        if limit == "localize_queue_timeout_s":
            await asyncio.sleep(0.2)  # the second waits for the worker past its deadline
        else:
            await asyncio.wait([second], timeout=5)
        gate.set()
        return await first, await second

    try:
        first, second = d.run(scenario())
        assert first.status == 200, first.body
        assert second.status == 503 and _code(second) == "overloaded", second.body
        assert what in second.json()["error"]["message"] and second.headers["retry-after"]
        services = d.app.state.services
        assert services.limiter.current == 0 and services.decode_budget.current == 0
    finally:
        d.stop()


def test_repeat_offenders_decay_and_threshold():
    from cloudvision_vps.server.core.offenders import WINDOW_S, RepeatOffenders

    now = [0.0]
    t = RepeatOffenders(after=3, delay_s=0.5, clock=lambda: now[0])
    assert [t.invalid("a") for _ in range(4)] == [0.0, 0.0, 0.0, 0.5]  # the 4th is over 3
    assert t.invalid("b") == 0.0  # another client is counted apart
    now[0] += 5 * WINDOW_S  # an offender that stops is forgiven
    assert t.count("a") < 0.1 and t.invalid("a") == 0.0
    assert RepeatOffenders(after=1, delay_s=0).invalid("a") == 0.0  # delay 0: off


def test_a_repeat_offender_waits_but_its_valid_requests_do_not(tmp_path):
    """Invalid localize answers beyond ``tarpit_after`` are delayed; the same key's valid
    requests are not, and a delayed refusal does not count as pending (it cannot fill
    ``max_pending`` and lock the others out)."""
    d = _driver(tmp_path, FakeEngine(), tarpit_after=2, tarpit_delay_s=2.0, max_pending=1)
    body, headers = _query()
    bad, bad_ctype = multipart([("image", "q.png", "image/png", b"\x89PNG not an image"),
                                ("request", None, None, b'{"camera": {}}')])
    bad_headers = {**ROBOT, "Content-Type": bad_ctype}
    url = f"/v1/maps/{d.map_id}/localize"
    services = d.app.state.services

    async def scenario():
        for _ in range(2):  # within the allowance: answered at once
            assert (await d.arequest("POST", url, bad_headers, bad)).status == 422
        assert services.metrics.tarpitted_total._value.get() == 0
        delayed = asyncio.ensure_future(d.arequest("POST", url, bad_headers, bad))
        for _ in range(500):
            if services.metrics.tarpitted_total._value.get():
                break
            await asyncio.sleep(0.01)
        ok = await d.arequest("POST", url, headers, body)  # max_pending 1: the waiting one
        return ok, delayed.done(), await delayed       # holds no pending place

    try:
        ok, delayed_done_first, delayed = d.run(scenario())
        assert ok.status == 200, ok.body
        assert not delayed_done_first  # the valid one was answered while the bad one waited
        assert delayed.status == 422 and _code(delayed) in {"invalid_input", "invalid_camera",
                                                            "invalid_image"}
        assert services.metrics.tarpitted_total._value.get() == 1
    finally:
        d.stop()
