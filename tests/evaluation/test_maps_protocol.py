"""The 7-Scenes map protocol: map points from all frames' depth (default) or the database's."""
import pytest

from cloudvision_vps.evaluation.maps import MAP_DEPTH, seven_scenes_maps


def test_unknown_map_depth_is_refused(tmp_path):
    with pytest.raises(ValueError, match="map_depth"):
        seven_scenes_maps(tmp_path, tmp_path / "maps", map_depth="queries")
    assert MAP_DEPTH == ("all", "database")


@pytest.mark.shared
def test_all_depth_map_uses_every_frame_but_database_images_only(shared_data, tmp_path):
    folder = shared_data / "7scenes-redkitchen-50"
    fast = {"pose_check": False, "calibration": "off"}  # which frames' depth, not the camera
    maps_all, queries = seven_scenes_maps(folder, tmp_path / "m", kinds=("lidar",), build_options=fast)
    maps_db, _ = seven_scenes_maps(folder, tmp_path / "m", kinds=("lidar",), map_depth="database",
                                   build_options=fast)
    names = [im.name for im in maps_all["lidar"].images]
    assert [n.split(".")[0] for n in names] == [f"frame-{i:06d}" for i in range(150, 200, 10)]
    assert names == [im.name for im in maps_db["lidar"].images]
    assert len(queries) == 45
    # the query frames' depth adds surface the database frames alone do not see
    assert maps_all["lidar"].num_points > maps_db["lidar"].num_points
