"""``cloudvision serve`` and ``cloudvision store check``. Light imports only; the server
packages are imported inside the command functions."""
from __future__ import annotations

import argparse


def _settings(args: argparse.Namespace, **overrides):
    from pydantic import ValidationError

    from cloudvision_vps.errors import UsageError

    from .core.settings import Settings

    if getattr(args, "store", None):
        overrides["store_dir"] = args.store
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        raise UsageError(f"invalid settings (CLOUDVISION_* environment): {exc}") from None


def cmd_serve(args: argparse.Namespace) -> int:
    import os

    import uvicorn

    from cloudvision_vps.errors import UsageError

    overrides = {}
    if args.host:
        overrides["host"] = args.host
    if args.port:
        overrides["port"] = args.port
    if args.workers is not None:
        overrides["workers"] = args.workers
    settings = _settings(args, **overrides)
    from .core.protocol import UVICORN_HTTP  # malformed requests get the JSON error body

    common = dict(host=settings.host, port=settings.port, proxy_headers=False,
                  server_header=False, http=UVICORN_HTTP)
    if settings.workers == 1 and args.app == DEFAULT_APP:
        from .app import create_app

        # the app logs one access line per request itself (core/logging.py): uvicorn's off
        uvicorn.run(create_app(settings), log_config=None, access_log=False, **common)
        return 0
    # worker processes (spawned) build their own app from the environment: hand them the
    # command-line overrides there, and this process's logging set-up
    for key, value in (("STORE_DIR", args.store), ("HOST", args.host), ("PORT", args.port),
                       ("WORKERS", args.workers)):
        if value:
            os.environ[f"CLOUDVISION_{key}"] = str(value)
    if ":" not in args.app:
        raise UsageError(f"--app {args.app!r}: expected module:factory")
    uvicorn.run(args.app, factory=True, workers=settings.workers,
                log_config=_child_log_config(), access_log=False, **common)
    return 0


DEFAULT_APP = "cloudvision_vps.server.app:create_app"


def _child_log_config() -> dict:
    """A ``logging.config.dictConfig`` of this process's root level and format, applied in
    every worker process by uvicorn."""
    import logging

    root = logging.getLogger()
    fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    if root.handlers and root.handlers[0].formatter is not None:
        fmt = root.handlers[0].formatter._fmt or fmt
    fmt = fmt.replace("%(name)s", "%(name)s[%(process)d]", 1)
    return {
        "version": 1, "disable_existing_loggers": False,
        "formatters": {"default": {"format": fmt}},
        "handlers": {"stderr": {"class": "logging.StreamHandler", "formatter": "default",
                                "stream": "ext://sys.stderr"}},
        "root": {"level": logging.getLevelName(root.level), "handlers": ["stderr"]},
    }


def cmd_store_check(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import CommandError, UsageError
    from cloudvision_vps.mapstore.store.factory import open_store

    settings = _settings(args)
    if settings.store_backend == "local" and not (settings.store_dir / "cloudvision.sqlite").is_file():
        raise UsageError(f"{settings.store_dir}: not a map store (no cloudvision.sqlite)")
    try:
        store = open_store(settings)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    try:
        findings = store.check(fix=args.fix)
    finally:
        store.close()
    problems = [f for f in findings if f.kind != "unfinished_job" and not f.fixed]
    if args.json:
        import json
        from dataclasses import asdict, is_dataclass

        print(json.dumps([asdict(f) if is_dataclass(f) else vars(f) for f in findings],
                         indent=2, default=str))
        return 1 if problems else 0
    for f in findings:
        mark = " [fixed]" if f.fixed else ""
        print(f"{f.kind:15s} {f.path}: {f.detail}{mark}")
    print(f"{len(findings)} finding(s), {sum(f.fixed for f in findings)} fixed, "
          f"store {getattr(store, 'root', settings.store_backend)}")
    return 1 if problems else 0


def register(cli) -> None:
    p = cli.command("serve", cmd_serve, help="run the localization server (HTTP API v1); "
                    "one access-log line per request (-q: warnings and errors only)",
                    extra="server")
    p.add_argument("--host", default=None, help="bind address (default: CLOUDVISION_HOST or "
                                                "127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default: CLOUDVISION_PORT "
                                                          "or 8000)")
    p.add_argument("--store", default=None, help="store folder (default: CLOUDVISION_STORE_DIR)")
    p.add_argument("--workers", type=int, default=None,
                   help="server processes sharing the port (default: CLOUDVISION_WORKERS or 1); "
                        "with the embedded store one of them runs the ingest jobs")
    p.add_argument("--app", default=DEFAULT_APP, metavar="MODULE:FACTORY",
                   help="import string of the app factory the processes call (advanced: e.g. "
                        "an app with another engine; default: %(default)s)")
    p = cli.command("check", cmd_store_check, group="store", group_help="the map store",
                    help="find orphan or partial map folders and temp files; --fix removes "
                         "them; exits 1 when problems remain", extra="server")
    p.add_argument("--json", action="store_true", help="print the findings as JSON")
    p.add_argument("--store", default=None, help="store folder (default: CLOUDVISION_STORE_DIR)")
    p.add_argument("--fix", action="store_true", help="remove leftovers, mark broken maps "
                                                      "unhealthy")
