"""Map format v1: round trips, corruption detection, atomic writes, hostile archives."""
from __future__ import annotations

import hashlib
import json
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.format import (
    DatabaseImage, MapData, MapFormatError, covis_from_rows, pack_map, read_map,
    read_map_metadata, unpack_map, verify_map, write_map,
)
from cloudvision_vps.mapstore.format import archive as archive_mod
from cloudvision_vps.mapstore.format import atomic, writer
from cloudvision_vps.mapstore.format.imagefile import image_size
from cloudvision_vps.mapstore.format.png import encode_png
from cloudvision_vps.mapstore.format.synthetic import make_toy_map


@pytest.fixture
def toy() -> MapData:
    return make_toy_map(num_points=80, num_images=4, seed=3)


@pytest.fixture
def map_dir(tmp_path, toy) -> Path:
    return write_map(toy, tmp_path / "map")


def rehash(folder: Path) -> None:
    """Rewrite manifest.json to match the files as they are (to reach the deeper checks)."""
    man = json.loads((folder / "manifest.json").read_text())
    for rel in man["files"]:
        data = (folder / rel).read_bytes()
        man["files"][rel] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    (folder / "manifest.json").write_text(json.dumps(man))


def edit_json(folder: Path, rel: str, fn) -> None:
    doc = json.loads((folder / rel).read_text())
    fn(doc)
    (folder / rel).write_text(json.dumps(doc))
    rehash(folder)


def expect_error(folder: Path, file: str, words: str, **kw) -> MapFormatError:
    with pytest.raises(MapFormatError) as ei:
        read_map(folder, **kw)
    err = ei.value
    assert err.file == file, str(err)
    assert words in err.problem, str(err)
    assert str(err).startswith(f"{file}: ")
    return err


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


# ----------------------------------------------------------------------------- round trips


def assert_same_map(a: MapData, b: MapData) -> None:
    for k in ("points", "covis_indptr", "covis_indices", "colors", "intensity"):
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None), k
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y), k
    assert a.metadata == b.metadata
    assert [im.name for im in a.images] == [im.name for im in b.images]
    for p, q in zip(a.images, b.images):
        assert p.camera == q.camera and p.data == q.data and p.timestamp == q.timestamp
        assert np.array_equal(p.T_map_cam.t, q.T_map_cam.t)  # JSON floats round-trip exactly
        assert np.abs(p.T_map_cam.R - q.T_map_cam.R).max() < 1e-12  # via the quaternion


@pytest.mark.parametrize("optional", [True, False])
def test_round_trip(tmp_path, optional):
    m = make_toy_map(num_points=50, num_images=3, seed=1, colors=optional, intensity=optional)
    path = write_map(m, tmp_path / "m")
    back = read_map(path)
    assert_same_map(m, back)
    assert (back.colors is not None) == optional and (path / "colors.npy").exists() == optional
    assert verify_map(path) == []
    info = read_map_metadata(path)
    assert (info.num_points, info.num_images, info.has_colors) == (50, 3, optional)
    assert info.metadata["source"]["kind"] == "synthetic"
    assert info.total_bytes == sum(f.stat().st_size for f in path.rglob("*")
                                   if f.is_file() and f.name != "manifest.json")


def test_round_trip_empty_covis_rows_and_edge_cases(tmp_path):
    cam = Camera("OPENCV", 8, 6, [5, 5, 3.5, 2.5, 0.1, -0.01, 0.001, 0.002])
    data = encode_png(np.zeros((6, 8, 3), np.uint8))
    R = Pose.exp(np.array([0.1, 0.2, 0.3, 2.0, -1.0, 0.5]))
    ims = [DatabaseImage(f"seq-01/{i}.png", cam, R, data, None if i else 1.5) for i in range(4)]
    indptr, indices = covis_from_rows([[], [3, 1, 1], [], []], num_points=5)
    assert indptr.tolist() == [0, 0, 2, 2, 2] and indices.tolist() == [1, 3]
    m = MapData(np.arange(15, dtype=np.float32).reshape(5, 3), ims, indptr, indices,
                metadata={"build": {"voxel_m": 0.05, "tags": ["a", None]}})
    back = read_map(write_map(m, tmp_path / "m"))
    assert_same_map(m, back)
    assert back.covisible(0).shape == (0,) and back.covisible(0).dtype == np.int32
    assert back.covisible(1).tolist() == [1, 3]
    lo, hi = back.bounds()
    assert lo.tolist() == [0, 1, 2] and hi.tolist() == [12, 13, 14]
    assert back.image_index("seq-01/2.png") == 2
    with pytest.raises(IndexError):
        back.covisible(4)
    # no images, no points
    empty = MapData(np.zeros((0, 3), np.float32), [], np.zeros(1, np.int64), np.zeros(0, np.int32))
    back = read_map(write_map(empty, tmp_path / "empty"))
    assert back.num_points == 0 and back.num_images == 0
    with pytest.raises(ValueError):
        back.bounds()


def test_read_without_images(map_dir, toy):
    m = read_map(map_dir, verify=False, load_images=False)
    assert all(im.data == b"" for im in m.images)
    assert np.array_equal(m.points, toy.points)


def test_image_size_sniffing():
    import cv2

    img = np.zeros((37, 53, 3), np.uint8)
    ok, jpg = cv2.imencode(".jpg", img)
    assert ok and image_size(jpg.tobytes()) == (53, 37)
    assert image_size(encode_png(img)) == (53, 37)
    ok, prog = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_size(prog.tobytes()) == (53, 37)
    app2 = b"\xff\xe2" + (65535).to_bytes(2, "big") + bytes(65533)  # e.g. an ICC profile
    big = prog.tobytes()[:2] + app2 * 2 + prog.tobytes()[2:]
    assert image_size(big) == (53, 37)  # the frame header comes after 128 KiB
    with pytest.raises(ValueError, match="SOF"):
        image_size(jpg.tobytes()[:20])
    with pytest.raises(ValueError):
        image_size(b"GIF89a....")


def test_symlinked_files_refused(map_dir, tmp_path):
    outside = tmp_path / "outside"
    (map_dir / "images").rename(outside)
    (map_dir / "images").symlink_to(outside)
    with pytest.raises(MapFormatError, match="outside the map folder"):
        read_map(map_dir)
    (map_dir / "images").unlink()
    outside.rename(map_dir / "images")
    read_map(map_dir)
    p = map_dir / "points.npy"
    p.rename(tmp_path / "points.npy")
    p.symlink_to(tmp_path / "points.npy")
    expect_error(map_dir, "points.npy", "symbolic link")


# ----------------------------------------------------------------------------- corruption


def test_missing_file(map_dir):
    (map_dir / "points.npy").unlink()
    expect_error(map_dir, "points.npy", "missing file")
    (map_dir / "manifest.json").unlink()
    expect_error(map_dir, "manifest.json", "missing file")


def test_not_a_folder(tmp_path):
    with pytest.raises(MapFormatError, match="not a map folder"):
        read_map(tmp_path / "nothing")


def test_truncated_array(map_dir):
    p = map_dir / "points.npy"
    p.write_bytes(p.read_bytes()[:-7])
    expect_error(map_dir, "points.npy", "size is")  # the manifest's size catches it first
    rehash(map_dir)
    expect_error(map_dir, "points.npy", "truncated")


def test_wrong_dtype_and_shape(map_dir, toy):
    np.save(map_dir / "points.npy", toy.points.astype(np.float64))
    rehash(map_dir)
    expect_error(map_dir, "points.npy", "dtype is <f8, expected <f4")
    np.save(map_dir / "points.npy", np.zeros((toy.num_points, 4), np.float32))
    rehash(map_dir)
    expect_error(map_dir, "points.npy", "shape is (80, 4), expected (N, 3)")
    np.save(map_dir / "points.npy", toy.points)
    np.save(map_dir / "colors.npy", toy.colors[:-1])
    rehash(map_dir)
    expect_error(map_dir, "colors.npy", "shape is (79, 3), expected (80, 3)")


def test_pickled_array_refused(map_dir):
    np.save(map_dir / "points.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    rehash(map_dir)
    expect_error(map_dir, "points.npy", "pickles are refused")


def test_out_of_range_covis_index(map_dir, toy):
    bad = toy.covis_indices.copy()
    bad[-1] = toy.num_points
    np.save(map_dir / "covis_indices.npy", bad)
    rehash(map_dir)
    expect_error(map_dir, "covis_indices.npy", f"point index {toy.num_points}")


def test_non_monotonic_indptr(map_dir, toy):
    bad = toy.covis_indptr.copy()
    bad[1], bad[2] = bad[2], bad[1]
    np.save(map_dir / "covis_indptr.npy", bad)
    rehash(map_dir)
    expect_error(map_dir, "covis_indptr.npy", "not monotonic")


def test_unsorted_covis_row_rejected_in_memory(toy):
    toy.covis_indices[[0, 1]] = toy.covis_indices[[1, 0]]
    with pytest.raises(MapFormatError, match="covis_indices.npy: row of image 0 is not strictly increasing"):
        toy.validate()


def test_flipped_byte_checksum(map_dir):
    p = map_dir / "points.npy"
    b = bytearray(p.read_bytes())
    b[-5] ^= 0x01
    p.write_bytes(bytes(b))
    expect_error(map_dir, "points.npy", "checksum mismatch")
    read_map(map_dir, verify=False)  # structurally still valid: only the checksum tells
    assert verify_map(map_dir)[0].startswith("points.npy: checksum mismatch")


def test_unknown_version(map_dir):
    edit_json(map_dir, "manifest.json", lambda d: d.update(format_version=2))
    expect_error(map_dir, "manifest.json", "unknown format version 2")


def test_unknown_version_in_metadata(map_dir):
    edit_json(map_dir, "metadata.json", lambda d: d.update(format_version=7))
    expect_error(map_dir, "metadata.json", "unknown format version 7")


def test_bad_camera_params(map_dir):
    edit_json(map_dir, "images.json", lambda d: d["images"][1]["camera"].update(params=[1, 2, 3]))
    expect_error(map_dir, "images.json", "bad camera params")
    edit_json(map_dir, "images.json",
              lambda d: d["images"][1]["camera"].update(params=[-50, 50, 30, 20]))
    expect_error(map_dir, "images.json", "focal length must be a positive normal number")


def test_non_rigid_pose(map_dir):
    def scale(d):
        q = d["images"][0]["T_map_cam"]["rotation"]
        for k in q:
            q[k] *= 1.5
    edit_json(map_dir, "images.json", scale)
    expect_error(map_dir, "images.json", "not rigid")


def test_non_rigid_pose_in_memory(toy):
    im = toy.images[0]
    toy.images[0] = DatabaseImage(im.name, im.camera, Pose(np.diag([1.0, 1.0, 1.2]), im.T_map_cam.t), im.data)
    with pytest.raises(MapFormatError, match="images.json: image 0 .* not rigid"):
        toy.validate()


@pytest.mark.parametrize("name", ["../evil.png", "/abs.png", "a\\b.png", "a//b.png", ".hidden", "x/../y.png", ""])
def test_unsafe_image_names(map_dir, name):
    def rename(d):
        d["images"][0]["name"] = d["images"][0]["file"] = name
    edit_json(map_dir, "images.json", rename)
    expect_error(map_dir, "images.json", "name is unsafe")


def test_duplicate_image_names(map_dir, toy):
    def dup(d):
        d["images"][1]["name"] = d["images"][1]["file"] = d["images"][0]["name"]
    edit_json(map_dir, "images.json", dup)
    expect_error(map_dir, "images.json", "duplicate path")
    im = toy.images[0]
    toy.images[1] = DatabaseImage(im.name.upper(), im.camera, im.T_map_cam, im.data)
    with pytest.raises(MapFormatError, match="differ only in case"):
        toy.validate()


def test_image_does_not_match_camera(map_dir, toy):
    (map_dir / "images" / toy.images[2].name).write_bytes(encode_png(np.zeros((10, 10, 3), np.uint8)))
    rehash(map_dir)
    expect_error(map_dir, f"images/{toy.images[2].name}", "10x10 pixels but its camera is 64x48")


def test_unknown_keys_and_unlisted_files(map_dir):
    (map_dir / "stray.txt").write_text("x")
    read_map(map_dir)  # the reader ignores files the manifest does not list ...
    assert verify_map(map_dir) == ["stray.txt: not listed in manifest.json"]  # ... verify reports them
    edit_json(map_dir, "images.json", lambda d: d["images"][0].update(exposure=1.0))
    expect_error(map_dir, "images.json", "unknown keys ['exposure']")


def test_verify_map_reports_every_file(map_dir, toy):
    (map_dir / "colors.npy").unlink()
    (map_dir / "images" / toy.images[0].name).write_bytes(b"\x89PNG junk")
    problems = verify_map(map_dir)
    assert len(problems) == 2
    assert problems[0] == "colors.npy: missing file (listed in manifest.json)"
    assert problems[1].startswith(f"images/{toy.images[0].name}: size is")


def test_validate_names_the_file(toy):
    toy.points = toy.points.astype(np.float64)
    with pytest.raises(MapFormatError, match=r"points.npy: dtype is float64, expected float32"):
        toy.validate()


# ----------------------------------------------------------------------------- atomic writes


def test_crash_mid_write_leaves_nothing(tmp_path, toy, monkeypatch):
    real = writer._FolderWriter.write_bytes

    def crash(self, rel, data):
        if rel == "images.json":
            raise OSError("disk on fire")
        return real(self, rel, data)

    monkeypatch.setattr(writer._FolderWriter, "write_bytes", crash)
    with pytest.raises(OSError, match="disk on fire"):
        write_map(toy, tmp_path / "map")
    assert list(tmp_path.iterdir()) == []


def test_crash_during_overwrite_keeps_old_map(map_dir, toy, monkeypatch):
    new = make_toy_map(num_points=30, num_images=2, seed=9)

    def crash(self, rel, a):
        raise OSError("power cut")

    monkeypatch.setattr(writer._FolderWriter, "write_npy", crash)
    with pytest.raises(OSError, match="power cut"):
        write_map(new, map_dir, overwrite=True)
    assert_same_map(read_map(map_dir), toy)
    assert leftovers(map_dir.parent) == []


def test_overwrite_must_be_explicit(map_dir, toy):
    new = make_toy_map(num_points=30, num_images=2, seed=9)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_map(new, map_dir)
    assert_same_map(read_map(map_dir), toy)
    write_map(new, map_dir, overwrite=True)
    assert_same_map(read_map(map_dir), new)
    assert leftovers(map_dir.parent) == []


def test_overwrite_refuses_a_folder_that_is_not_a_map(tmp_path, toy):
    other = tmp_path / "home"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(FileExistsError, match="not a map folder"):
        write_map(toy, other, overwrite=True)
    assert (other / "thesis.tex").read_text() == "precious"


def test_overwrite_without_atomic_exchange(map_dir, toy, monkeypatch):
    """The two-step fallback: success replaces; a failure of the second rename restores."""
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    new = make_toy_map(num_points=30, num_images=2, seed=9)
    write_map(new, map_dir, overwrite=True)
    assert_same_map(read_map(map_dir), new)
    real_rename = atomic.os.rename
    calls = []

    def flaky(src, dst):
        calls.append(Path(src).name)
        if len(calls) == 2:
            raise OSError("rename failed")
        return real_rename(src, dst)

    monkeypatch.setattr(atomic.os, "rename", flaky)
    with pytest.raises(OSError, match="rename failed"):
        write_map(toy, map_dir, overwrite=True)
    assert_same_map(read_map(map_dir), new)
    assert leftovers(map_dir.parent) == []


def test_invalid_map_is_not_written(tmp_path, toy):
    toy.covis_indptr = toy.covis_indptr.astype(np.int32)
    with pytest.raises(MapFormatError, match="covis_indptr.npy: dtype is int32, expected int64"):
        write_map(toy, tmp_path / "m")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- archives


@pytest.fixture
def archive(tmp_path, map_dir) -> Path:
    return pack_map(map_dir, tmp_path / "map.zip")


def test_pack_unpack_round_trip(tmp_path, map_dir, archive, toy):
    out = unpack_map(archive, tmp_path / "out")
    assert_same_map(read_map(out), toy)
    again = pack_map(map_dir, tmp_path / "again.zip")
    assert again.read_bytes() == archive.read_bytes()  # deterministic
    with zipfile.ZipFile(archive) as zf:
        assert zf.namelist()[0] == "manifest.json"
    with pytest.raises(FileExistsError):
        unpack_map(archive, out)
    with pytest.raises(FileExistsError):
        pack_map(map_dir, archive)


def test_pack_refuses_invalid_map(tmp_path, map_dir):
    (map_dir / "points.npy").write_bytes(b"")
    with pytest.raises(MapFormatError, match="cannot pack an invalid map: points.npy"):
        pack_map(map_dir, tmp_path / "bad.zip")
    assert not (tmp_path / "bad.zip").exists()


def hostile(tmp_path: Path, archive: Path, extra=(), skip=()) -> Path:
    """A copy of ``archive`` without the entries named in ``skip``, plus ``extra`` entries
    given as (ZipInfo or name, bytes)."""
    out = tmp_path / "hostile.zip"
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename not in skip:
                dst.writestr(info, src.read(info))
        for info, data in extra:
            dst.writestr(info, data)
    return out


def assert_refused(tmp_path: Path, zpath: Path, words: str, **kw) -> None:
    dest = tmp_path / "dest"
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(MapFormatError) as ei:
        unpack_map(zpath, dest, **kw)
    assert words in str(ei.value), str(ei.value)
    assert ei.value.file == str(zpath)
    assert not dest.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temp folder left


@pytest.mark.parametrize("name, words", [
    ("../evil.txt", "climbs out"),
    ("images/../../evil.txt", "climbs out"),
    ("/etc/evil.txt", "absolute path"),
    ("C:/evil.txt", "absolute path"),
    ("images\\..\\..\\evil.txt", "climbs out"),
    ("images\\evil.png", "backslash"),
])
def test_zip_slip(tmp_path, archive, name, words):
    assert_refused(tmp_path, hostile(tmp_path, archive, [(name, b"x")]), words)
    assert not (tmp_path.parent / "evil.txt").exists()


def test_nul_in_name(tmp_path, archive):
    z = hostile(tmp_path, archive, [("evil.txt", b"x")])
    data = z.read_bytes().replace(b"evil.txt", b"evi\x00.txt")
    z.write_bytes(data)
    assert_refused(tmp_path, z, "NUL")


def test_symlink_entry(tmp_path, archive):
    info = zipfile.ZipInfo("images/link.png")
    info.create_system = 3
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    assert_refused(tmp_path, hostile(tmp_path, archive, [(info, b"/etc/passwd")]), "symbolic link")


def test_duplicate_entries(tmp_path, archive):
    with pytest.warns(UserWarning):  # zipfile warns, and writes it anyway
        z = hostile(tmp_path, archive, [("points.npy", b"other")])
    assert_refused(tmp_path, z, "duplicate path 'points.npy'")
    z = hostile(tmp_path, archive, [("Points.npy", b"other")])
    assert_refused(tmp_path, z, "differ only in case")


def test_bomb_by_ratio(tmp_path, archive):
    info = zipfile.ZipInfo("intensity.npy")
    info.compress_type = zipfile.ZIP_DEFLATED
    z = hostile(tmp_path, archive, [(info, bytes(4 << 20))], skip={"intensity.npy"})
    assert_refused(tmp_path, z, "more than max_ratio = 100")


def test_bomb_by_declared_size(tmp_path, archive):
    total = sum(i.file_size for i in zipfile.ZipFile(archive).infolist())
    assert_refused(tmp_path, archive, "more than max_total_bytes", max_total_bytes=total - 1)
    unpack_map(archive, tmp_path / "ok", max_total_bytes=total)


def test_entry_larger_than_declared(tmp_path, archive, monkeypatch):
    """A central directory that under-declares an entry: the manifest disagrees; without that
    check, extraction stops at the declared size and the CRC check fails."""
    z = tmp_path / "lying.zip"
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as zf:
        info = zf.getinfo("points.npy")
    # central directory header: signature PK\1\2, uncompressed size at offset 24
    cd = data.find(b"PK\x01\x02")
    while True:
        name_len = int.from_bytes(data[cd + 28: cd + 30], "little")
        if data[cd + 46: cd + 46 + name_len] == b"points.npy":
            break
        cd = data.find(b"PK\x01\x02", cd + 4)
    data[cd + 24: cd + 28] = (info.file_size - 16).to_bytes(4, "little")
    z.write_bytes(bytes(data))
    assert_refused(tmp_path, z, f"entry 'points.npy' declares {info.file_size - 16} bytes, manifest.json says")
    monkeypatch.setattr(archive_mod, "_check_against_manifest", lambda *a: None)
    assert_refused(tmp_path, z, "damaged archive")


def test_too_many_files(tmp_path, archive):
    assert_refused(tmp_path, archive, "more than max_files = 3", max_files=3)


def test_entries_must_match_manifest(tmp_path, archive):
    assert_refused(tmp_path, hostile(tmp_path, archive, [("extra.txt", b"x")]), "not listed in manifest.json")
    assert_refused(tmp_path, hostile(tmp_path, archive, skip={"colors.npy"}), "lacks ['colors.npy']")
    assert_refused(tmp_path, hostile(tmp_path, archive, skip={"manifest.json"}), "no manifest.json")


def test_invalid_content_inside_archive(tmp_path, archive):
    with zipfile.ZipFile(archive) as zf:
        pts = zf.read("points.npy")
    flipped = bytearray(pts)
    flipped[-1] ^= 0xFF
    z = hostile(tmp_path, archive, [("points.npy", bytes(flipped))], skip={"points.npy"})
    assert_refused(tmp_path, z, "invalid map inside: points.npy: checksum mismatch")


def test_not_a_zip(tmp_path):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip at all")
    assert_refused(tmp_path, bad, "not a readable ZIP archive")


# ----------------------------------------------------------------------------- synthetic fixture


def test_toy_map_is_valid_deterministic_and_consistent():
    import cv2

    m = make_toy_map(num_points=200, num_images=5, seed=7)
    m.validate()
    again = make_toy_map(num_points=200, num_images=5, seed=7)
    assert_same_map(m, again)
    assert not np.array_equal(make_toy_map(200, 5, seed=8).points, m.points)
    for i, im in enumerate(m.images):
        p_cam = im.T_map_cam.inverse().transform(m.points)
        _, valid = im.camera.project(p_cam)
        assert np.array_equal(np.flatnonzero(valid), m.covisible(i))
        assert 0 < len(m.covisible(i)) < m.num_points  # partial views, not trivial
        rgb = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)
        assert rgb.shape == (im.camera.height, im.camera.width, 3)
        R = im.T_map_cam.R
        assert R[2, 1] < 0  # image "down" (camera y) points down in the map (z up)


def test_encode_png_decodes_exactly():
    import cv2

    img = np.random.default_rng(0).integers(0, 256, (7, 11, 3), dtype=np.uint8)
    dec = cv2.imdecode(np.frombuffer(encode_png(img), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(dec[..., ::-1], img)
    grey = img[..., 0]
    assert np.array_equal(cv2.imdecode(np.frombuffer(encode_png(grey), np.uint8), cv2.IMREAD_UNCHANGED), grey)
    with pytest.raises(ValueError):
        encode_png(img.astype(np.float32))


def test_public_api_and_light_import():
    import subprocess
    import sys

    import cloudvision_vps.mapstore.format as fmt

    assert sorted(fmt.__all__) == sorted(n for n in dir(fmt) if not n.startswith("_")
                                         and not isinstance(getattr(fmt, n), type(fmt)))
    code = ("import sys, cloudvision_vps.mapstore.format; "
            "print(sorted({'cv2', 'open3d', 'torch', 'scipy'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
