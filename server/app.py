"""The app factory: ``create_app(settings=None, engine_factory=None) -> FastAPI``.

Nothing happens at import. The lifespan opens the store, builds the engine (through
``engine_factory``, default: the real engine), resumes unfinished ingest jobs and preloads
maps, all in a worker thread; ``/readyz`` answers 200 once that is done.
"""
from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.openapi.utils import get_openapi

from . import viewer
from .api.openapi_headers import declare_headers
from .api.routes import jobs, localize, maps, probes, uploads, verify
from .api.schemas import LocalizeRequest
from .core.auth import KeyRing
from .core.errors import install_error_handlers
from .core.logging import RequestIdMiddleware
from .core.middleware import AdmissionMiddleware, CatchAllMiddleware
from .core.metrics import Metrics
from .core.settings import Settings, get_settings, unknown_env_names
from .services.container import Services
from .services.engine import EngineFactory, real_engine_factory

logger = logging.getLogger(__name__)
API_VERSION = "1.0.0"


def create_app(settings: Settings | None = None,
               engine_factory: EngineFactory | None = None) -> FastAPI:
    settings = settings if settings is not None else get_settings()
    unknown = unknown_env_names()
    if unknown:
        logger.warning("ignoring unknown environment variables (typos?): %s", ", ".join(unknown))
    factory = engine_factory or real_engine_factory
    keyring = KeyRing(settings.api_keys)
    services = Services(settings=settings, keyring=keyring, metrics=Metrics())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if not len(keyring):
            logger.warning("no API keys configured: every /v1 request will answer 401")
        await run_in_threadpool(services.start, factory)
        logger.info("ready: store %s", settings.store_dir)
        try:
            yield
        finally:
            await run_in_threadpool(services.stop)

    app = FastAPI(
        title="CloudVision", version=API_VERSION, lifespan=lifespan,
        generate_unique_id_function=lambda route: route.name,  # operationId: the function's
        description="Visual localization of camera-only robots in prebuilt LiDAR maps "
                    "(docs/api.md).",
    )
    app.state.services = services
    app.add_middleware(CatchAllMiddleware)  # innermost: a 500 keeps the connection
    app.add_middleware(AdmissionMiddleware, services=services)  # before any body or auth
    app.add_middleware(RequestIdMiddleware)  # outermost: every answer has its id
    install_error_handlers(app)
    app.include_router(probes.router)
    for module in (maps, uploads, jobs, localize, verify):
        app.include_router(module.router, prefix="/v1")
    app.include_router(viewer.router)
    app.openapi = lambda: _openapi(app)
    return app


def _openapi(app: FastAPI) -> dict:
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(title=app.title, version=app.version, description=app.description,
                         routes=app.routes)
    # the multipart 'request' part is parsed by hand: publish its schema for the SDK
    extra = LocalizeRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, sub in extra.pop("$defs", {}).items():
        components.setdefault(name, sub)
    components["LocalizeRequest"] = extra
    schema["components"]["securitySchemes"] = {
        "bearer": {"type": "http", "scheme": "bearer"},
        "apiKey": {"type": "apiKey", "in": "header", "name": "X-API-Key"},
    }
    for path, ops in schema.get("paths", {}).items():
        if path.startswith("/v1/"):
            for op in ops.values():
                op["security"] = [{"bearer": []}, {"apiKey": []}]
    declare_headers(schema)
    app.openapi_schema = schema
    return schema
