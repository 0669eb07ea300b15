"""The I/O-free core shared by ``Client`` and ``AsyncClient``.

Every API call is written once, here, as a generator that *yields* what it needs done
(``Send`` a request, ``Sleep`` a while) and receives the outcome (an ``httpx.Response``, or
the transport exception thrown into it). The sync and async clients only drive these
generators with blocking or awaiting I/O, so request building, response parsing, retries
and job polling cannot drift apart between them.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import random
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Generator, Mapping
from urllib.parse import quote

import httpx

from cloudvision_vps.geometry import Camera

from .archive import pack_folder
from .errors import (
    APIError, ConnectError, InvalidArgumentError, JobFailedError, JobTimeoutError, TimeoutError,
    TransportError, error_for_status,
)
from .imaging import DEFAULT_JPEG_QUALITY, ImageInput, encode_image
from .models import Job, LocalizationResult, MapInfo, Prior

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]
DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
UPLOAD_CHUNK = 1 << 20
RESUMABLE_THRESHOLD = 64 << 20  # archives larger than this go as a resumable upload
UPLOAD_PART = 16 << 20          # bytes per PATCH of a resumable upload


# --------------------------------------------------------------------------- actions
@dataclass
class FileBody:
    """A request body streamed from a file (``size`` bytes from ``start``), reporting
    ``progress(start + bytes_sent, total or size)``."""

    path: Path
    size: int
    progress: ProgressCallback | None = None
    chunk_size: int = UPLOAD_CHUNK
    start: int = 0
    total: int | None = None

    def chunks(self):
        sent, total = 0, self.total or self.size
        if self.progress:
            self.progress(self.start, total)
        with open(self.path, "rb") as f:
            f.seek(self.start)
            while sent < self.size and (chunk := f.read(min(self.chunk_size, self.size - sent))):
                sent += len(chunk)
                yield chunk
                if self.progress:
                    self.progress(self.start + sent, total)


@dataclass
class Send:
    """Send one request; the driver answers with the ``httpx.Response``."""

    method: str
    path: str
    params: dict | None = None
    data: dict | None = None
    files: dict | None = None
    body: FileBody | None = None
    headers: dict = field(default_factory=dict)


@dataclass
class Sleep:
    seconds: float


Op = Generator["Send | Sleep", Any, Any]


# --------------------------------------------------------------------------- retries
@dataclass
class RetryPolicy:
    """Exponential backoff with jitter: attempt ``n`` (0-based) waits
    ``backoff * 2**n * U(0.5, 1.5)`` seconds, at most ``max_backoff``; a 503's
    ``Retry-After`` is honoured instead when it is at most ``max_retry_after``."""

    retries: int = 3
    backoff: float = 0.5
    max_backoff: float = 20.0
    max_retry_after: float = 60.0
    rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        if not (isinstance(self.retries, int) and self.retries >= 0):
            raise InvalidArgumentError(f"retries must be a non-negative integer, got {self.retries!r}")
        if not self.backoff >= 0:
            raise InvalidArgumentError(f"backoff must be >= 0 seconds, got {self.backoff!r}")

    def delay(self, attempt: int, retry_after: float | None = None) -> float:
        if retry_after is not None:
            return min(retry_after, self.max_retry_after)
        return min(self.max_backoff, self.backoff * 2**attempt * self.rng.uniform(0.5, 1.5))


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("Retry-After")
    try:
        seconds = float(value) if value is not None else None
    except ValueError:  # an HTTP date: not worth parsing, use our own backoff
        return None
    return seconds if seconds is not None and math.isfinite(seconds) and seconds >= 0 else None


def raise_for_response(response: httpx.Response) -> None:
    """Raise the ``APIError`` subclass for an error answer (docs/api.md error body)."""
    if response.status_code < 400:
        return
    request_id = response.headers.get("X-Request-ID")
    code, message = "http_error", response.reason_phrase or "error"
    try:
        err = response.json()["error"]
        code, message = str(err.get("code", code)), str(err.get("message", message))
        request_id = err.get("request_id") or request_id
    except (ValueError, KeyError, TypeError, AttributeError):
        if response.text:
            message = response.text[:200]
    raise error_for_status(response.status_code, code, message, request_id,
                           _retry_after(response))


def _parse(response: httpx.Response, parse: Callable[[Any], Any]) -> Any:
    try:
        return parse(response.json())
    except (ValueError, KeyError, TypeError) as exc:
        raise APIError(response.status_code, "invalid_response",
                       f"unexpected answer from {response.request.url}: {exc}",
                       response.headers.get("X-Request-ID")) from None


_RETRY_STATUSES = (502, 503, 504)  # a proxy or the server said "not now", nothing was done


def _resendable(send: Send) -> bool:
    """A body that can be sent again (in memory; a file body reopens its file)."""
    return send.body is None or isinstance(send.body, FileBody)


def _map_path(map_id: str) -> str:
    if not isinstance(map_id, str) or not map_id:
        raise InvalidArgumentError(f"map_id must be a non-empty string, got {map_id!r}")
    return f"/v1/maps/{quote(map_id, safe='')}"


# --------------------------------------------------------------------------- the operations
class Operations:
    """The API calls as generators (see the module docstring)."""

    def __init__(self, retry: RetryPolicy):
        self.retry = retry

    def request(self, send: Send, retry_status: bool = True) -> Op:
        """Send with retries; -> the successful ``httpx.Response``.

        Connection failures (nothing was sent) are retried for every call. Only when
        ``retry_status`` (idempotent calls and localize, which changes nothing on the server):
        502/503/504 answers and a connection lost after sending (reset, closed keep-alive
        connection, nothing answered). Timeouts after sending are not retried: the server
        may still be working on it, and a retry would add load.
        """
        attempt = 0
        while True:
            try:
                response = yield send
            except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
                if attempt < self.retry.retries:
                    delay = self.retry.delay(attempt)
                    log.warning("%s %s: %s; retry %d/%d in %.2f s", send.method, send.path,
                                exc, attempt + 1, self.retry.retries, delay)
                    attempt += 1
                    yield Sleep(delay)
                    continue
                cls = TimeoutError if isinstance(exc, httpx.TimeoutException) else ConnectError
                raise cls(f"{send.method} {send.path}: {exc}") from exc
            except httpx.TimeoutException as exc:
                raise TimeoutError(f"{send.method} {send.path}: {type(exc).__name__} {exc}") from exc
            except httpx.TransportError as exc:
                if retry_status and attempt < self.retry.retries and _resendable(send):
                    delay = self.retry.delay(attempt)
                    log.warning("%s %s: %s: %s; retry %d/%d in %.2f s", send.method, send.path,
                                type(exc).__name__, exc, attempt + 1, self.retry.retries, delay)
                    attempt += 1
                    yield Sleep(delay)
                    continue
                raise TransportError(f"{send.method} {send.path}: {exc}") from exc
            if response.status_code in _RETRY_STATUSES and retry_status \
                    and attempt < self.retry.retries:
                ra = _retry_after(response) if response.status_code == 503 else None
                delay = self.retry.delay(attempt, ra)
                log.warning("%s %s: %d; retry %d/%d in %.2f s", send.method, send.path,
                            response.status_code, attempt + 1, self.retry.retries, delay)
                attempt += 1
                yield Sleep(delay)
                continue
            raise_for_response(response)
            return response

    # ----------------------------------------------------------------- maps and jobs
    def list_maps(self) -> Op:
        """Every page of ``GET /v1/maps``."""
        maps, params = [], {"limit": 1000}
        while True:
            r = yield from self.request(Send("GET", "/v1/maps", params=dict(params)))
            maps += _parse(r, lambda d: [MapInfo.from_dict(m) for m in d["maps"]])
            token = r.json().get("next_page_token")
            if not token:
                return maps
            params["page_token"] = token

    def get_map(self, map_id: str) -> Op:
        r = yield from self.request(Send("GET", _map_path(map_id)))
        return _parse(r, MapInfo.from_dict)

    def delete_map(self, map_id: str) -> Op:
        yield from self.request(Send("DELETE", _map_path(map_id)))
        return None

    def get_job(self, job_id: str) -> Op:
        if not isinstance(job_id, str) or not job_id:
            raise InvalidArgumentError(f"job_id must be a non-empty string, got {job_id!r}")
        r = yield from self.request(Send("GET", f"/v1/jobs/{quote(job_id, safe='')}"))
        return _parse(r, Job.from_dict)

    def upload_map(self, path_or_archive: str | os.PathLike, name: str | None,
                   progress: ProgressCallback | None, resumable: bool | None = None,
                   idempotency_key: str | None = None, part_size: int = UPLOAD_PART) -> Op:
        """One POST (archives up to RESUMABLE_THRESHOLD, unless ``resumable``) or a resumable
        upload in ``part_size`` parts that survives broken connections. Both carry an
        ``Idempotency-Key`` (``idempotency_key`` or a new UUID): calling again with the same
        key after a lost answer gives the same map, never a second one."""
        path = Path(path_or_archive)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such map folder or archive")
        tmp = None
        try:
            if path.is_dir():
                tmp = tempfile.TemporaryDirectory(prefix="cloudvision-upload-")
                archive = Path(tmp.name) / f"{path.name or 'map'}.zip"
                log.info("packing %s into %s", path, archive)
                pack_folder(path, archive)
            else:
                archive = path
            size = archive.stat().st_size
            params = {"name": name if name is not None else path.stem}
            key = idempotency_key or uuid.uuid4().hex
            if resumable or (resumable is None and size > RESUMABLE_THRESHOLD):
                r = yield from self._upload_resumable(archive, size, params, key, progress,
                                                      part_size)
            else:
                body = FileBody(archive, size, progress)
                send = Send("POST", "/v1/maps", params=params, body=body,
                            headers={"Content-Type": "application/octet-stream",
                                     "Content-Length": str(size), "Idempotency-Key": key})
                # not re-sent on its own (a large body); the caller may retry the call with
                # the same idempotency_key and gets the same map
                r = yield from self.request(send, retry_status=False)
            return _parse(r, lambda d: Job.from_dict(d["job"]))
        finally:
            if tmp is not None:
                tmp.cleanup()

    def _upload_resumable(self, archive: Path, size: int, params: dict, key: str,
                          progress: ProgressCallback | None, part_size: int) -> Op:
        """POST /v1/uploads, PATCH parts from the server's offset (asked again after a
        broken connection), commit with the archive's SHA-256 -> the commit's response."""
        if not (isinstance(part_size, int) and part_size > 0):
            raise InvalidArgumentError(f"part_size must be a positive integer, got {part_size!r}")
        h = hashlib.sha256()
        with open(archive, "rb") as f:
            while chunk := f.read(UPLOAD_CHUNK):
                h.update(chunk)
        r = yield from self.request(Send("POST", "/v1/uploads", params=params,
                                         headers={"Upload-Length": str(size)}))
        url = f"/v1/uploads/{quote(str(r.json()['upload_id']), safe='')}"
        offset, failures = 0, 0
        while offset < size:
            n = min(part_size, size - offset)
            send = Send("PATCH", url, body=FileBody(archive, n, progress, start=offset, total=size),
                        headers={"Content-Type": "application/offset+octet-stream",
                                 "Upload-Offset": str(offset), "Content-Length": str(n)})
            try:
                r = yield from self.request(send, retry_status=False)
                offset, failures = int(r.headers["Upload-Offset"]), 0
                continue
            except (TransportError, APIError) as exc:
                if isinstance(exc, APIError) and not (
                        exc.status == 409 and exc.code in ("offset_mismatch", "upload_busy")
                        or exc.status >= 500):
                    raise
                failures += 1
                if failures > self.retry.retries:
                    raise
                log.warning("upload part at %d: %s; asking the server where to resume", offset, exc)
                yield Sleep(self.retry.delay(failures - 1))
            state = yield from self.request(Send("GET", url))
            offset = int(_parse(state, lambda d: d["offset"]))
        r = yield from self.request(Send("POST", f"{url}/commit", params={"sha256": h.hexdigest()},
                                         headers={"Idempotency-Key": key}))
        return r

    def wait_for_job(self, job: "Job | str", timeout: float, poll: float,
                     on_update: Callable[[Job], None] | None = None) -> Op:
        job_id = job.job_id if isinstance(job, Job) else job
        if not (timeout > 0 and poll > 0):
            raise InvalidArgumentError(f"timeout and poll must be > 0 seconds, got {timeout}, {poll}")
        deadline = time.monotonic() + timeout
        while True:
            current = yield from self.get_job(job_id)
            if on_update:
                on_update(current)
            if current.state == "succeeded":
                return current
            if current.state == "failed":
                raise JobFailedError(current)
            left = deadline - time.monotonic()
            if left <= 0:
                raise JobTimeoutError(current, timeout)
            yield Sleep(min(poll, left))

    # ----------------------------------------------------------------- localize
    def localize(self, map_id: str, image: ImageInput, camera: "Camera | Mapping[str, Any]",
                 prior: "Prior | Mapping[str, Any] | None", timestamp: float | None,
                 top_k: int | None, image_format: str = "jpeg",
                 jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                 deadline_ms: float | None = None) -> Op:
        request = build_localize_request(camera, prior, timestamp, top_k, deadline_ms)
        try:
            filename, data, content_type = encode_image(image, image_format, jpeg_quality)
        except (ValueError, TypeError) as exc:
            if isinstance(exc, (InvalidArgumentError, FileNotFoundError)):
                raise
            raise InvalidArgumentError(str(exc)) from exc
        send = Send("POST", f"{_map_path(map_id)}/localize",
                    files={"image": (filename, data, content_type)},
                    data={"request": json.dumps(request)})
        r = yield from self.request(send)
        return _parse(r, LocalizationResult.from_dict)


def build_localize_request(camera, prior, timestamp, top_k, deadline_ms=None) -> dict[str, Any]:
    """The ``request`` JSON part of a localize call, validated field by field."""
    if isinstance(camera, Camera):
        cam = camera.to_dict()
    elif isinstance(camera, Mapping):
        try:
            cam = Camera.from_dict(camera).to_dict()
        except (ValueError, TypeError) as exc:
            raise InvalidArgumentError(f"camera: {exc}") from None
    else:
        raise InvalidArgumentError(f"camera must be a Camera or a dict, got {type(camera).__name__}")
    out: dict[str, Any] = {"camera": cam}
    if timestamp is not None:
        if isinstance(timestamp, bool) or not isinstance(timestamp, (int, float)):
            raise InvalidArgumentError(f"timestamp must be a number of seconds, got {timestamp!r}")
        ts = float(timestamp)
        if not math.isfinite(ts):
            raise InvalidArgumentError(f"timestamp must be finite, got {timestamp!r}")
        out["timestamp"] = ts
    if prior is not None:
        out["prior"] = prior.to_dict() if isinstance(prior, Prior) else dict(prior)
    if top_k is not None:
        if isinstance(top_k, bool) or int(top_k) != top_k or top_k < 1:
            raise InvalidArgumentError(f"top_k must be a positive integer, got {top_k!r}")
        out.setdefault("options", {})["top_k"] = int(top_k)
    if deadline_ms is not None:
        if isinstance(deadline_ms, bool) or not isinstance(deadline_ms, (int, float)) \
                or not math.isfinite(deadline_ms) or not 0 < deadline_ms <= 600_000:
            raise InvalidArgumentError(f"deadline_ms must be a number in (0, 600000], got "
                                       f"{deadline_ms!r}")
        out.setdefault("options", {})["deadline_ms"] = float(deadline_ms)
    return out
