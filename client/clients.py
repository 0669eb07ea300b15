"""``Client`` (blocking) and ``AsyncClient`` (asyncio/anyio): thin drivers of ``_core``.

    with Client("http://localhost:8000", api_key="...") as cv:
        job = cv.wait_for_job(cv.upload_map("maps/office"))
        result = cv.localize(job.map_id, "frame.png", camera)
        if result.localized:
            print(result.T_map_cam)

Both take ``base_url`` (default: env ``CLOUDVISION_URL``), ``api_key`` (default: env
``CLOUDVISION_API_KEY``), ``timeout`` (seconds or an ``httpx.Timeout``), ``retries`` (for
connection failures, and for 503 on idempotent calls and localize) and ``transport`` (an
``httpx`` transport, e.g. ``httpx.ASGITransport(app)`` to talk to an app in-process).
"""
from __future__ import annotations

import asyncio
import os
import time
from typing import Any, Callable, Mapping

import httpx

from cloudvision_vps.geometry import Camera

from ._core import (
    DEFAULT_TIMEOUT, UPLOAD_PART, FileBody, Op, Operations, ProgressCallback, RetryPolicy, Send,
    Sleep,
)
from .errors import InvalidArgumentError
from .imaging import DEFAULT_JPEG_QUALITY, ImageInput
from .models import Job, LocalizationResult, MapInfo, Prior

__all__ = ["Client", "AsyncClient"]

USER_AGENT = "cloudvision-client/0.1"


def _settings(base_url: str | None, api_key: str | None) -> tuple[str, str]:
    base_url = base_url or os.environ.get("CLOUDVISION_URL")
    api_key = api_key or os.environ.get("CLOUDVISION_API_KEY")
    if not base_url:
        raise InvalidArgumentError("no server URL: pass base_url or set CLOUDVISION_URL")
    if not api_key:
        raise InvalidArgumentError("no API key: pass api_key or set CLOUDVISION_API_KEY")
    return base_url, api_key


class _BaseClient:
    """Settings and request building common to both clients."""

    def __init__(self, base_url: str | None, api_key: str | None,
                 timeout: float | httpx.Timeout | None, retries: int, backoff: float):
        self.base_url, api_key = _settings(base_url, api_key)
        self._headers = {"Authorization": f"Bearer {api_key}", "User-Agent": USER_AGENT}
        self._timeout = DEFAULT_TIMEOUT if timeout is None else httpx.Timeout(timeout)
        self._ops = Operations(RetryPolicy(retries=retries, backoff=backoff))

    def _build(self, http: httpx.Client | httpx.AsyncClient, send: Send, content: Any) -> httpx.Request:
        return http.build_request(
            send.method, send.path, params=send.params, data=send.data, files=send.files,
            content=content, headers=send.headers,
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.base_url!r})"


class Client(_BaseClient):
    """Blocking client of the CloudVision HTTP API (see the module docstring)."""

    def __init__(self, base_url: str | None = None, api_key: str | None = None, *,
                 timeout: float | httpx.Timeout | None = None, retries: int = 3,
                 backoff: float = 0.5, transport: httpx.BaseTransport | None = None):
        super().__init__(base_url, api_key, timeout, retries, backoff)
        self._http = httpx.Client(base_url=self.base_url, headers=self._headers,
                                  timeout=self._timeout, transport=transport)

    def _run(self, op: Op) -> Any:
        try:
            action = next(op)
            while True:
                if isinstance(action, Sleep):
                    time.sleep(action.seconds)
                    action = op.send(None)
                    continue
                body = _sync_chunks(action.body) if action.body else None
                try:
                    response = self._http.send(self._build(self._http, action, body))
                except httpx.HTTPError as exc:
                    action = op.throw(exc)
                else:
                    action = op.send(response)
        except StopIteration as stop:
            return stop.value
        finally:
            op.close()

    # ----------------------------------------------------------------- API
    def list_maps(self) -> list[MapInfo]:
        """All maps visible to this key."""
        return self._run(self._ops.list_maps())

    def get_map(self, map_id: str) -> MapInfo:
        return self._run(self._ops.get_map(map_id))

    def delete_map(self, map_id: str) -> None:
        """Delete a map (admin keys only)."""
        return self._run(self._ops.delete_map(map_id))

    def get_job(self, job_id: str) -> Job:
        return self._run(self._ops.get_job(job_id))

    def upload_map(self, path_or_archive: str | os.PathLike, name: str | None = None,
                   progress: ProgressCallback | None = None, *, resumable: bool | None = None,
                   idempotency_key: str | None = None, part_size: int = UPLOAD_PART) -> Job:
        """Upload a map folder (packed first) or a map archive; -> the ingest ``Job``
        (``job.map_id`` is the new map's id). ``progress(bytes_sent, total)`` is called as
        the archive streams. Archives over 64 MiB (or any, with ``resumable=True``) go in
        ``part_size`` parts that resume where the server stopped after a broken connection;
        every upload carries an ``Idempotency-Key`` (a new UUID unless given): calling again
        with the same ``idempotency_key`` after a lost answer never makes a second map."""
        return self._run(self._ops.upload_map(path_or_archive, name, progress, resumable,
                                              idempotency_key, part_size))

    def wait_for_job(self, job: Job | str, timeout: float = 600.0, poll: float = 1.0,
                     on_update: Callable[[Job], None] | None = None) -> Job:
        """Poll until the job succeeds (-> the final ``Job``); ``JobFailedError`` if it
        fails, ``JobTimeoutError`` after ``timeout`` seconds."""
        return self._run(self._ops.wait_for_job(job, timeout, poll, on_update))

    def localize(self, map_id: str, image: ImageInput, camera: Camera | Mapping[str, Any],
                 prior: Prior | Mapping[str, Any] | None = None,
                 timestamp: float | None = None, top_k: int | None = None, *,
                 image_format: str = "jpeg",
                 jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                 deadline_ms: float | None = None) -> LocalizationResult:
        """Localize one image: a path, PNG/JPEG bytes, or an (H, W, 3) uint8 RGB array.

        Arrays and PNG files go as JPEG of ``jpeg_quality`` unless ``image_format="png"``
        (lossless; files then go as they are); JPEG files are never re-encoded.
        A query that cannot be localized is not an error: ``result.localized`` is False.
        ``deadline_ms``: the query's time budget in the engine (no new alignment after it;
        the best pose so far, or not localized); default: the server's.
        """
        return self._run(self._ops.localize(map_id, image, camera, prior, timestamp, top_k,
                                            image_format, jpeg_quality, deadline_ms))

    # ----------------------------------------------------------------- lifetime
    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AsyncClient(_BaseClient):
    """Async client; same methods as ``Client``, as coroutines."""

    def __init__(self, base_url: str | None = None, api_key: str | None = None, *,
                 timeout: float | httpx.Timeout | None = None, retries: int = 3,
                 backoff: float = 0.5, transport: httpx.AsyncBaseTransport | None = None):
        super().__init__(base_url, api_key, timeout, retries, backoff)
        self._http = httpx.AsyncClient(base_url=self.base_url, headers=self._headers,
                                       timeout=self._timeout, transport=transport)

    async def _run(self, op: Op) -> Any:
        try:
            action = next(op)
            while True:
                if isinstance(action, Sleep):
                    await asyncio.sleep(action.seconds)
                    action = op.send(None)
                    continue
                body = _async_chunks(action.body) if action.body else None
                try:
                    response = await self._http.send(self._build(self._http, action, body))
                except httpx.HTTPError as exc:
                    action = op.throw(exc)
                else:
                    action = op.send(response)
        except StopIteration as stop:
            return stop.value
        finally:
            op.close()

    # ----------------------------------------------------------------- API
    async def list_maps(self) -> list[MapInfo]:
        return await self._run(self._ops.list_maps())

    async def get_map(self, map_id: str) -> MapInfo:
        return await self._run(self._ops.get_map(map_id))

    async def delete_map(self, map_id: str) -> None:
        return await self._run(self._ops.delete_map(map_id))

    async def get_job(self, job_id: str) -> Job:
        return await self._run(self._ops.get_job(job_id))

    async def upload_map(self, path_or_archive: str | os.PathLike, name: str | None = None,
                         progress: ProgressCallback | None = None, *,
                         resumable: bool | None = None, idempotency_key: str | None = None,
                         part_size: int = UPLOAD_PART) -> Job:
        """See ``Client.upload_map`` (packing a folder blocks the event loop meanwhile)."""
        return await self._run(self._ops.upload_map(path_or_archive, name, progress, resumable,
                                                    idempotency_key, part_size))

    async def wait_for_job(self, job: Job | str, timeout: float = 600.0, poll: float = 1.0,
                           on_update: Callable[[Job], None] | None = None) -> Job:
        return await self._run(self._ops.wait_for_job(job, timeout, poll, on_update))

    async def localize(self, map_id: str, image: ImageInput,
                       camera: Camera | Mapping[str, Any],
                       prior: Prior | Mapping[str, Any] | None = None,
                       timestamp: float | None = None,
                       top_k: int | None = None, *, image_format: str = "jpeg",
                       jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                       deadline_ms: float | None = None) -> LocalizationResult:
        return await self._run(self._ops.localize(map_id, image, camera, prior, timestamp, top_k,
                                                  image_format, jpeg_quality, deadline_ms))

    # ----------------------------------------------------------------- lifetime
    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()


def _sync_chunks(body: FileBody):
    yield from body.chunks()


async def _async_chunks(body: FileBody):
    for chunk in body.chunks():  # small blocking reads; the send itself is awaited
        yield chunk
