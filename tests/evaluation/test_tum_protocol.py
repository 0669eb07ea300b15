"""The tum-fr1-rpy protocol of ``cloudvision eval --tum`` on a handful of the real frames
(20 map frames, 4 database images, 2 queries; skips without the shared data)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.evaluation.maps import TUM_FR1_CAMERA, tum_maps, tum_maps_dir

SEVEN_SCENES = None  # set by the fixture: the 7-Scenes kitchen frames are the negatives


@pytest.fixture(scope="module")
def tum_subset(shared_data, tmp_path_factory):
    """A TUM folder of links to frames 326-349 of tum-fr1-rpy with its own protocol files."""
    global SEVEN_SCENES
    SEVEN_SCENES = shared_data / "7scenes-redkitchen-50"
    src = shared_data / "tum-fr1-rpy"
    if not (src / "queries_gt.txt").is_file():
        pytest.skip(f"{src} not found")
    root = tmp_path_factory.mktemp("tum")
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    assoc = [ln.split() for ln in (src / "associations.txt").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")][326:350]
    for t_rgb, rgb, t_d, depth in assoc:
        (root / rgb).symlink_to(src / rgb)
        (root / depth).symlink_to(src / depth)
    (root / "rgb.txt").write_text("".join(f"{a[0]} {a[1]}\n" for a in assoc))
    (root / "depth.txt").write_text("".join(f"{a[2]} {a[3]}\n" for a in assoc))
    (root / "groundtruth.txt").symlink_to(src / "groundtruth.txt")
    (root / "map_frames.txt").write_text("".join(f"{a[0]}\n" for a in assoc[:20]))
    (root / "db_frames.txt").write_text("".join(f"{a[0]}\n" for a in assoc[:20:5]))
    q = [ln for ln in (src / "queries_gt.txt").read_text().splitlines() if not ln.startswith("#")]
    (root / "queries_gt.txt").write_text("# name tx ty tz qx qy qz qw\n" + "\n".join(q[:2]) + "\n")
    return root


@pytest.mark.shared
def test_tum_maps_follow_the_protocol_files(tum_subset, tmp_path):
    # the protocol's files, not the camera: no pose check, no calibration refinement
    maps, queries = tum_maps(tum_subset, tmp_path, ("lidar",),
                             build_options={"pose_check": False, "calibration": "off"})
    m = maps["lidar"]
    db = [ln.strip() for ln in (tum_subset / "db_frames.txt").read_text().splitlines()]
    assert [im.name.rsplit(".", 1)[0] for im in m.images] == db
    assert m.images[0].camera.model == "FULL_OPENCV" and m.metadata["build"]["num_frames"] == 20
    assert len(queries) == 2 and queries.queries[0].camera.model == "FULL_OPENCV"
    assert queries.queries[0].image_path.name == queries.queries[0].name + ".jpg"
    assert tum_maps_dir(tmp_path, TUM_FR1_CAMERA) != tum_maps_dir(tmp_path, "PINHOLE:525,525,319.5,239.5")
    (tum_subset / "map_frames.txt").rename(tum_subset / "map_frames.bak")
    try:
        with pytest.raises(FileNotFoundError, match="map_frames.txt"):
            tum_maps(tum_subset, tmp_path / "other")
    finally:
        (tum_subset / "map_frames.bak").rename(tum_subset / "map_frames.txt")


@pytest.mark.shared
def test_eval_tum_command(tum_subset, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["eval", "--tum", str(tum_subset), "--rows", "retrieval,sift", "--retriever",
               "thumbnail", "--camera", "PINHOLE:525,525,319.5,239.5", "--out", str(out),
               "--negatives", str(SEVEN_SCENES), "--max-negatives", "3",
               "--build-option", "pose_check=false", "--build-option", "calibration=off"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "evaluating 2 queries (tum" in captured.err and "3 negatives" in captured.err
    assert "Wrong-but-localized" in captured.out
    data = json.loads((out / "results.json").read_text())
    assert data["metadata"]["camera"] == "PINHOLE:525,525,319.5,239.5"
    sift = data["rows"][1]
    assert sift["summary"]["n"] == 2 and len(sift["negatives"]) == 3
    neg = sift["summary"]["trust"]["negatives"]
    assert neg["n"] == 3 and neg["localized"] == sum(q["status"] == "localized" for q in sift["negatives"])
    assert data["rows"][0]["summary"]["trust"]["negatives"]["localized"] == 3  # retrieval always answers
    errs = [q["error_t_m"] for q in sift["queries"] if q["error_t_m"] is not None]
    assert errs and np.median(errs) < 0.25  # real frames 0-3 frames from the map: SIFT + PnP finds them
