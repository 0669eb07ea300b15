"""Table I rows. Each has ``key``, ``label``, ``map_points`` and
``localize(image_rgb, camera) -> (T_map_cam | None, info)`` (see ``base.Row``).

- ``retrieval.RetrievalOnly``: the top-1 retrieved database pose;
- ``sift_pnp.SiftPnP``: SIFT + PnP-RANSAC on the LiDAR map (hloc-style);
- ``sfm.triangulate_map``: the SfM map that ``engine_row.EngineRow`` ("sfm") aligns against;
- ``engine_row.EngineRow``: the engine ("ours", "raw", "sfm").

Nothing is imported here: each module pulls its heavy dependencies when used.
"""
