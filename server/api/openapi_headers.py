"""Response headers in the OpenAPI schema: every answer's ``X-Request-ID``, ``Retry-After`` on
503 and 409 ``idempotency_key_in_use``, ``Idempotent-Replayed`` on the upload answers, and
``Location`` / ``Upload-Offset`` on the resumable-upload ones (see docs/api.md)."""
from __future__ import annotations

HEADERS = {
    "X-Request-ID": {"description": "the request's id (echoed when the client sent a valid one)",
                     "schema": {"type": "string"}},
    "Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "integer"}},
    "Idempotent-Replayed": {"description": "'true' when the answer is the one of an earlier "
                            "request with the same Idempotency-Key (or upload)",
                            "schema": {"type": "string", "enum": ["true"]}},
    "Location": {"description": "the new upload's URL", "schema": {"type": "string"}},
    "Upload-Offset": {"description": "bytes of the upload received so far",
                      "schema": {"type": "integer"}},
}
_REPLAYABLE = {"create_map", "commit_upload"}


def declare_headers(schema: dict) -> dict:
    """Add the headers to ``schema`` (an OpenAPI dict) in place -> the schema."""
    schema.setdefault("components", {})["headers"] = HEADERS

    def ref(name: str) -> dict:
        return {"$ref": f"#/components/headers/{name}"}

    for ops in schema.get("paths", {}).values():
        for op in ops.values():
            for status, resp in op.get("responses", {}).items():
                headers = resp.setdefault("headers", {})
                headers["X-Request-ID"] = ref("X-Request-ID")
                if status in ("503", "409"):
                    headers["Retry-After"] = ref("Retry-After")
                if op.get("operationId") in _REPLAYABLE and status == "202":
                    headers["Idempotent-Replayed"] = ref("Idempotent-Replayed")
                if op.get("operationId") == "create_upload" and status == "201":
                    headers["Location"] = ref("Location")
                    headers["Upload-Offset"] = ref("Upload-Offset")
                if "Upload-Offset" in headers and op.get("operationId") != "create_upload":
                    headers["Upload-Offset"] = ref("Upload-Offset")
    return schema
