"""eval --gt-format: ground truth in the pose layouts localize writes (hloc, kitti, tum)."""
import numpy as np
import pytest

from cloudvision_vps.client.posesfile import write_poses
from cloudvision_vps.evaluation.queries import QuerySetError, read_pose_file_queries
from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.imagefile import encode_png


@pytest.mark.parametrize("fmt", ["cloudvision", "hloc", "kitti"])
def test_gt_formats_give_the_same_queries(tmp_path, fmt):
    cam = Camera("PINHOLE", 8, 6, [5.0, 5.0, 3.5, 2.5])
    rng = np.random.default_rng(1)
    names = ["b.png", "a.png", "c.png"]  # file order != name order: kitti goes by name
    for n in names:
        (tmp_path / n).write_bytes(encode_png(np.zeros((6, 8, 3), np.uint8)))
    poses = {n: Pose.exp(rng.normal(size=6)) for n in sorted(names)}
    gt = write_poses(tmp_path / "gt.txt", list(poses.items()), fmt)
    qs = read_pose_file_queries(tmp_path, gt, cam, pose_format=fmt)
    assert [q.image_path.name for q in qs.queries] == sorted(names)
    for q in qs.queries:
        np.testing.assert_allclose(q.T_map_cam.matrix(), poses[q.image_path.name].matrix(), atol=1e-6)
    if fmt == "kitti":
        gt.write_text(gt.read_text() * 2)
        with pytest.raises(QuerySetError, match="more poses than the 3 images"):
            read_pose_file_queries(tmp_path, gt, cam, pose_format=fmt)
