"""Exceptions raised by the CloudVision SDK.

The tree (catch the widest class you can handle)::

    CloudVisionError
    ├── InvalidArgumentError       the SDK refused an argument before sending anything
    │                              (also a builtin ValueError and TypeError)
    ├── TransportError             the request did not get an HTTP answer
    │   ├── ConnectError           no connection (nothing was sent; always safe to retry)
    │   └── TimeoutError           connect/read/write/pool timeout (also a builtin TimeoutError)
    ├── APIError                   the server answered with an error status
    │   ├── AuthenticationError    401 missing or invalid API key
    │   ├── PermissionDeniedError  403 the key's role is too low for the call
    │   ├── NotFoundError          404 unknown map or job
    │   ├── PayloadTooLargeError   413 map archive or image above the server's limit
    │   ├── InvalidInputError      422 bad image, camera or request fields
    │   ├── OverloadedError        503 server busy or not ready (``retry_after`` seconds)
    │   └── ServerError            other 5xx
    ├── JobFailedError             an ingest job ended in state "failed"
    └── JobTimeoutError            ``wait_for_job`` gave up (also a builtin TimeoutError)

Other error statuses (400, 409, 415) raise ``APIError`` itself. Every ``APIError`` carries
``status``, ``code`` (the machine code of docs/api.md, e.g. ``"map_not_found"``), ``message``
and ``request_id`` (quote it when reporting a problem).
"""
from __future__ import annotations

import builtins
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from .models import Job

__all__ = [
    "CloudVisionError", "InvalidArgumentError", "TransportError", "ConnectError", "TimeoutError", "APIError",
    "AuthenticationError", "PermissionDeniedError", "NotFoundError", "PayloadTooLargeError",
    "InvalidInputError", "OverloadedError", "ServerError", "JobFailedError", "JobTimeoutError",
]


class CloudVisionError(Exception):
    """Base of every exception the SDK raises on purpose."""


class InvalidArgumentError(CloudVisionError, ValueError, TypeError):
    """An argument the SDK checks itself (camera, timestamp, ids, timeouts...) is invalid;
    nothing was sent. A ``ValueError`` (and ``TypeError``) too, for code written before."""


class TransportError(CloudVisionError):
    """The request got no HTTP answer (network, DNS, TLS, timeout)."""


class ConnectError(TransportError):
    """Could not connect to the server; the request was not sent."""


class TimeoutError(TransportError, builtins.TimeoutError):  # noqa: A001 (httpx does the same)
    """A connect, read, write or pool timeout (see ``httpx.Timeout``)."""


class APIError(CloudVisionError):
    """The server answered with an error status (4xx/5xx) and, usually, a JSON error body."""

    def __init__(self, status: int, code: str, message: str, request_id: str | None = None):
        rid = f" (request {request_id})" if request_id else ""
        super().__init__(f"{status} {code}: {message}{rid}")
        self.status = status
        self.code = code
        self.message = message
        self.request_id = request_id

    def __reduce__(self):
        return (type(self), (self.status, self.code, self.message, self.request_id))


class AuthenticationError(APIError):
    """401: the API key is missing or not valid."""


class PermissionDeniedError(APIError):
    """403: the API key is valid but its role may not make this call."""


class NotFoundError(APIError):
    """404: the map or job does not exist (or the id is malformed)."""


class PayloadTooLargeError(APIError):
    """413: the upload is larger than the server accepts."""


class InvalidInputError(APIError):
    """422: the image, camera or another request field is invalid."""


class OverloadedError(APIError):
    """503: the server is busy (``overloaded``) or still loading (``not_ready``)."""

    def __init__(self, status: int, code: str, message: str, request_id: str | None = None,
                 retry_after: float | None = None):
        super().__init__(status, code, message, request_id)
        self.retry_after = retry_after

    def __reduce__(self):
        return (type(self), (self.status, self.code, self.message, self.request_id,
                             self.retry_after))


class ServerError(APIError):
    """A 5xx other than 503: a fault on the server side."""


class JobFailedError(CloudVisionError):
    """An ingest job finished in state ``failed``; ``job`` holds the final ``Job``."""

    def __init__(self, job: "Job"):
        super().__init__(f"job {job.job_id} (map {job.map_id}) failed: {job.message or 'no message'}")
        self.job = job

    def __reduce__(self):
        return (type(self), (self.job,))


class JobTimeoutError(CloudVisionError, builtins.TimeoutError):
    """``wait_for_job`` reached its timeout; ``job`` holds the last state seen."""

    def __init__(self, job: "Job", timeout: float):
        super().__init__(
            f"job {job.job_id} still {job.state} ({job.progress:.0%}) after {timeout:g} s"
        )
        self.job = job
        self.timeout = timeout

    def __reduce__(self):
        return (type(self), (self.job, self.timeout))


#: HTTP status -> exception class (5xx other than 503 -> ServerError, others -> APIError).
STATUS_ERRORS: dict[int, type[APIError]] = {
    401: AuthenticationError,
    403: PermissionDeniedError,
    404: NotFoundError,
    413: PayloadTooLargeError,
    422: InvalidInputError,
    503: OverloadedError,
}


def error_for_status(status: int, code: str, message: str, request_id: str | None,
                     retry_after: float | None = None) -> APIError:
    """The exception instance for an error answer."""
    cls = STATUS_ERRORS.get(status) or (ServerError if status >= 500 else APIError)
    if cls is OverloadedError:
        return OverloadedError(status, code, message, request_id, retry_after)
    return cls(status, code, message, request_id)
