"""A small in-memory stand-in of the HTTP API (docs/api.md), for SDK tests only.

It follows the document's routes, roles, error bodies and answers, and has knobs to inject
what a real server does rarely: 503 with Retry-After, failing jobs, slow jobs.
"""
from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response

from cloudvision_vps.geometry import Camera

ROLE_LEVEL = {"robot": 1, "scout": 2, "admin": 3}


@dataclass
class FakeState:
    keys: dict[str, str]
    max_upload_bytes: int = 10 * 2**20
    polls_to_finish: int = 2          # GETs of a job before it succeeds
    overload_next: int = 0            # answer this many next requests with 503
    retry_after: str = "0"
    maps: dict = field(default_factory=dict)
    jobs: dict = field(default_factory=dict)
    uploads: dict = field(default_factory=dict)   # map_id -> bytes received
    localize_requests: list = field(default_factory=list)
    calls: list = field(default_factory=list)     # (method, path) of every request


def error(status: int, code: str, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message, "request_id": "req-1"}},
                        status_code=status, headers={"X-Request-ID": "req-1", **(headers or {})})


def create_fake_app(state: FakeState) -> FastAPI:
    app = FastAPI()

    @app.middleware("http")
    async def auth_and_overload(request: Request, call_next):
        state.calls.append((request.method, request.url.path))
        if state.overload_next > 0:
            state.overload_next -= 1
            return error(503, "overloaded", "busy", {"Retry-After": state.retry_after})
        if request.url.path.startswith("/v1/"):
            auth = request.headers.get("Authorization", "")
            key = auth[7:] if auth.startswith("Bearer ") else request.headers.get("X-API-Key")
            role = state.keys.get(key or "")
            if role is None:
                return error(401, "unauthorized", "missing or invalid API key")
            need = "robot"
            if request.method == "POST" and request.url.path == "/v1/maps":
                need = "scout"
            if request.method == "DELETE":
                need = "admin"
            if ROLE_LEVEL[role] < ROLE_LEVEL[need]:
                return error(403, "forbidden", f"needs role {need}")
        response = await call_next(request)
        response.headers["X-Request-ID"] = "req-1"
        return response

    @app.post("/v1/maps", status_code=202)
    async def upload(request: Request, name: str = ""):
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > state.max_upload_bytes:
                return error(413, "payload_too_large", "archive too large")
        map_id, job_id = f"m{uuid.uuid4().hex[:8]}", f"j{uuid.uuid4().hex[:8]}"
        state.uploads[map_id] = bytes(body)
        state.maps[map_id] = {
            "map_id": map_id, "name": name, "state": "ingesting", "created_at": "2024-01-01T00:00:00Z",
            "num_points": 0, "num_images": 0, "bounds": {"min": [0, 0, 0], "max": [0, 0, 0]},
            "metadata": {}, "message": "",
        }
        failing = not bytes(body).startswith(b"PK")  # not a ZIP archive
        state.jobs[job_id] = {
            "job_id": job_id, "kind": "ingest", "map_id": map_id, "state": "queued",
            "progress": 0.0, "message": "", "created_at": "t0", "updated_at": "t0",
            "_polls": 0, "_fail": failing,
        }
        return {"job": public(state.jobs[job_id]), "map_id": map_id}

    @app.get("/v1/jobs/{job_id}")
    async def get_job(job_id: str):
        job = state.jobs.get(job_id)
        if job is None:
            return error(404, "job_not_found", f"no job {job_id}")
        job["_polls"] += 1
        if job["_polls"] >= state.polls_to_finish:
            job["state"] = "failed" if job["_fail"] else "succeeded"
            job["message"] = "not a map archive" if job["_fail"] else ""
            job["progress"] = 1.0
            state.maps[job["map_id"]]["state"] = "failed" if job["_fail"] else "ready"
        else:
            job["state"], job["progress"] = "running", job["_polls"] / state.polls_to_finish
        return public(job)

    @app.get("/v1/maps")
    async def list_maps():
        return {"maps": list(state.maps.values())}

    @app.get("/v1/maps/{map_id}")
    async def get_map(map_id: str):
        if map_id not in state.maps:
            return error(404, "map_not_found", f"no map {map_id}")
        return state.maps[map_id]

    @app.delete("/v1/maps/{map_id}")
    async def delete_map(map_id: str):
        if state.maps.pop(map_id, None) is None:
            return error(404, "map_not_found", f"no map {map_id}")
        return Response(status_code=204)

    @app.post("/v1/maps/{map_id}/localize")
    async def localize(map_id: str, request: Request):
        if map_id not in state.maps:
            return error(404, "map_not_found", f"no map {map_id}")
        form = await request.form()
        image = await form["image"].read()
        req = json.loads(form["request"])
        state.localize_requests.append({"image": image, "request": req,
                                        "filename": form["image"].filename})
        try:
            cam = Camera.from_dict(req["camera"])
        except (KeyError, ValueError) as exc:
            return error(422, "invalid_camera", str(exc))
        if image[:8] != b"\x89PNG\r\n\x1a\n" and image[:3] != b"\xff\xd8\xff":
            return error(422, "invalid_image", "not a PNG or JPEG")
        if cam.width < 8:  # the fake's way of saying "cannot localize this"
            return {"status": "not_localized", "request_id": "req-1", "map_id": map_id,
                    "timestamp": req.get("timestamp"), "T_map_cam": None, "covariance": None,
                    "confidence": 0.0, "references": [], "num_points": 0,
                    "timings_ms": {"total": 1.0}, "message": "too few inliers"}
        # A pose that encodes what was received, so tests can check the round trip.
        t = [float(cam.width), float(cam.height), float(len(image))]
        return {"status": "localized", "request_id": "req-1", "map_id": map_id,
                "timestamp": req.get("timestamp"),
                "T_map_cam": {"translation": t, "rotation": {"x": 0, "y": 0, "z": 0.6, "w": 0.8}},
                "covariance": [float(i == j) * 1e-4 for i in range(6) for j in range(6)],
                "confidence": 0.9, "references": ["000001.png"], "num_points": 321,
                "timings_ms": {"decode": 1.0, "total": 5.0}, "message": ""}

    return app


def public(job: dict) -> dict:
    return {k: v for k, v in job.items() if not k.startswith("_")}
