"""The HTTP/1.1 protocol of ``cloudvision serve``: uvicorn's h11 protocol whose answer to a
request it cannot parse (a CR or NUL inside a header, a malformed request line) is the API's
JSON error body with an ``X-Request-ID``, not uvicorn's plain-text 400.

Passed to uvicorn as ``http="cloudvision_vps.server.core.protocol:JsonErrorH11Protocol"``.
"""
from __future__ import annotations

import json

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from .logging import new_request_id


def bad_request_body(request_id: str, message: str) -> bytes:
    return json.dumps({"error": {"code": "bad_request", "message": message,
                                 "request_id": request_id}}).encode()


class JsonErrorH11Protocol(H11Protocol):
    def send_400_response(self, msg: str) -> None:
        rid = new_request_id()
        body = bad_request_body(rid, "malformed HTTP request (request line or headers)")
        headers = [(b"content-type", b"application/json"), (b"connection", b"close"),
                   (b"content-length", str(len(body)).encode()),
                   (b"x-request-id", rid.encode())]
        try:
            for event in (h11.Response(status_code=400, headers=headers, reason=b"Bad Request"),
                          h11.Data(data=body), h11.EndOfMessage()):
                self.transport.write(self.conn.send(event))
        except h11.LocalProtocolError:  # the connection's state allows no answer: just close
            pass
        self.transport.close()


# for uvicorn.run(..., http=UVICORN_HTTP) (a string: worker processes import it)
UVICORN_HTTP = f"{__name__}:{JsonErrorH11Protocol.__name__}"
