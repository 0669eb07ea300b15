"""Print the OpenAPI schema of the app as YAML: ``python -m cloudvision_vps.server.openapi >
openapi.yaml`` (a test fails when the committed file drifts from the app)."""
from __future__ import annotations

import sys


def openapi_yaml() -> str:
    import yaml

    from .app import create_app
    from .core.settings import Settings

    app = create_app(Settings(_env_file=None), engine_factory=lambda s: None)
    return yaml.safe_dump(app.openapi(), sort_keys=False, allow_unicode=True, width=100)


def main() -> int:
    sys.stdout.write(openapi_yaml())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
