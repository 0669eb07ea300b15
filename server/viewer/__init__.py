"""The browser viewer: ``router`` (mount with ``app.include_router(router)``) serves a single
static page at ``/viewer/`` (HTML + JS, no build step, no CDN) and one JSON endpoint,
``GET /viewer/api/maps/{map_id}/bev``, a bird's-eye view of a map (downsampled points and the
database camera poses). The page lists maps, draws the BEV, and localizes a dropped image
through ``POST /v1/maps/{id}/localize``, then shows the pose on the map and the map points
reprojected on the image."""
from .routes import router

__all__ = ["router"]
