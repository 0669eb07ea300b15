"""The app with the viewer mounted, the embedded store and the service tests' fake engine:
``python tests/deploy/serve_viewer.py PORT`` (settings from CLOUDVISION_* variables)."""
from __future__ import annotations

import sys
from pathlib import Path

import uvicorn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cloudvision_vps.server.app import create_app  # noqa: E402
from cloudvision_vps.server.core.settings import Settings  # noqa: E402
from cloudvision_vps.server.viewer import router  # noqa: E402
from server.fakes import FakeEngine, FakePrepared  # noqa: E402

from cloudvision_vps.geometry import Pose  # noqa: E402


class FirstPoseEngine(FakeEngine):
    """The service tests' fake engine, but the localized pose is the first database image's
    full pose (rotation too), so the viewer's reprojection has something to show."""

    def prepare_map(self, map_data, progress=None):
        poses = [[*map(float, im.T_map_cam.t), *map(float, im.T_map_cam.quat_xyzw())]
                 for im in map_data.images]
        return FakePrepared([im.name for im in map_data.images], poses)

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        positions = FakePrepared(prepared.names, [p[:3] for p in prepared.poses])
        result = super().localize(positions, image_rgb, camera, prior, options)
        if result.T_map_cam is not None:
            p = prepared.poses[0]
            result.T_map_cam = Pose.from_quat_xyzw(p[3:7], p[:3])
        return result


if __name__ == "__main__":
    app = create_app(Settings(), engine_factory=lambda s: FirstPoseEngine())
    if not any(getattr(r, "path", "").startswith("/viewer") for r in app.routes):
        app.include_router(router)
    uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning")
