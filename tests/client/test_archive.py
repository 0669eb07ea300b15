"""The SDK packs a map folder with the standard library, to the bytes of the map format's
``pack_map`` (docs/map-format.md, "Archive"), and reads nothing of the folder but the files its
manifest lists."""
import json
import shutil
import zipfile

import pytest

from cloudvision_vps.client.archive import pack_folder
from cloudvision_vps.mapstore.format import pack_map, unpack_map


def test_same_bytes_as_pack_map(toy_map_dir, tmp_path):
    sdk = pack_folder(toy_map_dir, tmp_path / "sdk.zip")
    ref = pack_map(toy_map_dir, tmp_path / "ref.zip")
    assert sdk.read_bytes() == ref.read_bytes()
    with zipfile.ZipFile(sdk) as zf:
        assert zf.namelist()[0] == "manifest.json"
    unpack_map(sdk, tmp_path / "back")  # the server's hostile-archive checks accept it


def test_stray_files_are_not_sent(toy_map_dir, tmp_path):
    folder = tmp_path / "m"
    shutil.copytree(toy_map_dir, folder)
    (folder / ".DS_Store").write_bytes(b"junk")
    (folder / "images" / "notes.txt").write_text("not listed")
    sdk = pack_folder(folder, tmp_path / "sdk.zip")
    assert sdk.read_bytes() == pack_map(toy_map_dir, tmp_path / "ref.zip").read_bytes()


@pytest.mark.parametrize("name", ["../outside.bin", "/etc/passwd", "a\\b", "images/./x", "C:x"])
def test_unsafe_manifest_names_are_refused(toy_map_dir, tmp_path, name):
    folder = tmp_path / "m"
    shutil.copytree(toy_map_dir, folder)
    doc = json.loads((folder / "manifest.json").read_text())
    doc["files"][name] = {"sha256": "0" * 64, "size": 1}
    (folder / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="unsafe file name"):
        pack_folder(folder, tmp_path / "x.zip")


def test_not_a_map_folder(tmp_path):
    with pytest.raises(ValueError, match="no manifest.json"):
        pack_folder(tmp_path, tmp_path / "x.zip")
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a map manifest"):
        pack_folder(tmp_path, tmp_path / "x.zip")


def test_listed_file_missing(toy_map_dir, tmp_path):
    folder = tmp_path / "m"
    shutil.copytree(toy_map_dir, folder)
    victim = sorted(p for p in (folder / "images").iterdir())[0]
    victim.unlink()
    with pytest.raises(ValueError, match="not a regular file"):
        pack_folder(folder, tmp_path / "x.zip")
