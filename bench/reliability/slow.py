"""Slow and heavy clients against a running server (issue #17.2): connections that send 1 kB
of a localize body and stall, clients that send huge 16-bit PNGs, and one normal robot whose
latency is compared with and without them."""
from __future__ import annotations

import json
import socket
import threading
import time
from collections import Counter
from urllib.parse import urlsplit

import numpy as np


def _multipart(image: bytes, camera: dict, boundary: str = "cvbenchB0undary") -> tuple[bytes, str]:
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"request\"\r\n\r\n"
            f"{json.dumps({'camera': camera})}\r\n--{boundary}\r\nContent-Disposition: "
            f"form-data; name=\"image\"; filename=\"q.png\"\r\nContent-Type: image/png\r\n\r\n")
    body = head.encode() + image + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


class StalledConnections:
    """``n`` raw connections kept open, each having sent the headers of a localize request and
    1 kB of its body, then nothing; one the server cuts is replaced at once (an attacker
    reconnects). ``close()`` -> the answers the server gave them."""

    def __init__(self, base_url: str, api_key: str, map_id: str, image: bytes, camera: dict,
                 n: int = 8, sent_bytes: int = 1024):
        u = urlsplit(base_url)
        body, ctype = _multipart(image, camera)
        self.addr = (u.hostname, u.port)
        self.first = (f"POST /v1/maps/{map_id}/localize HTTP/1.1\r\nHost: {u.hostname}\r\n"
                      f"Authorization: Bearer {api_key}\r\nContent-Type: {ctype}\r\n"
                      f"Content-Length: {len(body)}\r\n\r\n").encode() + body[:sent_bytes]
        self.statuses: Counter = Counter()
        self.stop = threading.Event()
        self.socks = [self._open() for _ in range(n)]
        self.thread = threading.Thread(target=self._watch, daemon=True)
        self.thread.start()

    def _open(self) -> socket.socket:
        s = socket.create_connection(self.addr, timeout=30)
        s.sendall(self.first)
        return s

    def _watch(self) -> None:
        import select

        while not self.stop.is_set():
            readable, _, _ = select.select(self.socks, [], [], 0.2)
            for s in readable:
                try:
                    data = s.recv(4096)
                except OSError:
                    data = b""
                self.statuses[data.split(b" ", 2)[1].decode() if data else "closed"] += 1
                s.close()
                self.socks[self.socks.index(s)] = self._open()

    def close(self) -> dict:
        self.stop.set()
        self.thread.join(5)
        for s in self.socks:
            s.close()
        return {"answers": dict(self.statuses), "still_open_at_end": len(self.socks)}


def huge_png(side: int = 6000) -> tuple[bytes, dict]:
    """A flat 16-bit RGB PNG of side x side pixels (compresses to a few hundred kB; decoding it
    takes side * side * 6 bytes) and its camera."""
    import cv2

    img = np.zeros((side, side, 3), np.uint16)
    img[:, :, 1] = 30000
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    f = 0.8 * side
    return buf.tobytes(), {"model": "PINHOLE", "width": side, "height": side,
                           "params": [f, f, (side - 1) / 2, (side - 1) / 2]}


class HeavyClients:
    """``n`` threads posting ``image`` (with ``camera``) in a loop, no retries; counts the
    statuses."""

    def __init__(self, base_url: str, api_key: str, map_id: str, image: bytes, camera: dict,
                 n: int = 8):
        import httpx

        self.statuses: Counter = Counter()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        body, ctype = _multipart(image, camera)
        url = f"{base_url}/v1/maps/{map_id}/localize"
        headers = {"Authorization": f"Bearer {api_key}", "Content-Type": ctype}

        def loop():
            with httpx.Client(timeout=120) as c:
                while not self.stop.is_set():
                    try:
                        status = str(c.post(url, content=body, headers=headers).status_code)
                    except httpx.HTTPError as exc:
                        status = type(exc).__name__
                    with self.lock:
                        self.statuses[status] += 1

        self.threads = [threading.Thread(target=loop, daemon=True) for _ in range(n)]
        for t in self.threads:
            t.start()

    def close(self) -> dict:
        self.stop.set()
        for t in self.threads:
            t.join(150)
        return {"statuses": dict(self.statuses)}


def normal_robot(base_url: str, api_key: str, map_id: str, image: bytes, camera: dict,
                 requests: int) -> dict:
    """One SDK client localizing ``requests`` times in a row -> latencies and failures."""
    from cloudvision_vps.client import Client

    ms, failures = [], Counter()
    with Client(base_url, api_key=api_key, timeout=120, retries=3) as cv:
        for _ in range(requests):
            t0 = time.perf_counter()
            try:
                cv.localize(map_id, image, camera, image_format="png")
            except Exception as exc:  # noqa: BLE001 - every failure is a figure
                failures[type(exc).__name__] += 1
                continue
            ms.append(1e3 * (time.perf_counter() - t0))
    return {"ok": len(ms), "failures": dict(failures),
            "p50_ms": round(float(np.percentile(ms, 50)), 1) if ms else float("nan"),
            "p95_ms": round(float(np.percentile(ms, 95)), 1) if ms else float("nan")}
