"""``cloudvision serve`` and ``cloudvision store check``. Light imports only; the server
packages are imported inside the command functions."""
from __future__ import annotations

import argparse


def _settings(args: argparse.Namespace, **overrides):
    from pydantic import ValidationError

    from cloudvision.cli.main import CommandError

    from .core.settings import Settings

    if getattr(args, "store", None):
        overrides["store_dir"] = args.store
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        raise CommandError(f"invalid settings (CLOUDVISION_* environment): {exc}") from None


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app

    overrides = {}
    if args.host:
        overrides["host"] = args.host
    if args.port:
        overrides["port"] = args.port
    settings = _settings(args, **overrides)
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None,
                proxy_headers=False, server_header=False)
    return 0


def cmd_store_check(args: argparse.Namespace) -> int:
    from cloudvision.cli.main import CommandError
    from cloudvision.mapstore.store.factory import open_store

    settings = _settings(args)
    if settings.store_backend == "local" and not (settings.store_dir / "cloudvision.sqlite").is_file():
        raise CommandError(f"{settings.store_dir}: not a map store (no cloudvision.sqlite)")
    try:
        store = open_store(settings)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    try:
        findings = store.check(fix=args.fix)
    finally:
        store.close()
    for f in findings:
        mark = " [fixed]" if f.fixed else ""
        print(f"{f.kind:15s} {f.path}: {f.detail}{mark}")
    problems = [f for f in findings if f.kind != "unfinished_job" and not f.fixed]
    print(f"{len(findings)} finding(s), {sum(f.fixed for f in findings)} fixed, "
          f"store {getattr(store, 'root', settings.store_backend)}")
    return 1 if problems else 0


def register(cli) -> None:
    p = cli.command("serve", cmd_serve, help="run the localization server (HTTP API v1)")
    p.add_argument("--host", default=None, help="bind address (default: CLOUDVISION_HOST or "
                                                "127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default: CLOUDVISION_PORT "
                                                          "or 8000)")
    p.add_argument("--store", default=None, help="store folder (default: CLOUDVISION_STORE_DIR)")
    p = cli.command("check", cmd_store_check, group="store", group_help="the map store",
                    help="find orphan or partial map folders and temp files; --fix removes them")
    p.add_argument("--store", default=None, help="store folder (default: CLOUDVISION_STORE_DIR)")
    p.add_argument("--fix", action="store_true", help="remove leftovers, mark broken maps "
                                                      "unhealthy")
