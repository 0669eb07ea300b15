"""Flip one byte in each kind of stored file and see what the server reports.

Each kind of file gets its own map, so one restart shows them all: a corrupted map must be
``unhealthy`` with a reason naming the file, and the untouched map must keep serving.
"""
from __future__ import annotations

import json
from pathlib import Path

# kind -> the file inside the published map folder (maps/<id>/)
KINDS = {
    "points": "map/points.npy",
    "images": "map/images/000000.png",
    "covis": "map/covis_indices.npy",
    "manifest": "map/manifest.json",
    "metadata": "map/metadata.json",
    "prepared_features": "prepared/ref_features_0.npy",
    "prepared_descriptors": "prepared/descriptors.npy",
    "prepared_index": "prepared/index.faiss",
    "prepared_manifest": "prepared/prepared.json",
}


def flip_byte(path: Path) -> int:
    """Change one byte in the second half of ``path`` -> its offset. JSON files keep valid
    JSON (one digit becomes another: the hard case); other files get one bit flipped."""
    data = bytearray(path.read_bytes())
    start = len(data) // 2
    if path.suffix == ".json":
        for i in list(range(start, len(data))) + list(range(0, start)):
            if chr(data[i]).isdigit():
                data[i] = ord("7") if data[i] != ord("7") else ord("3")
                break
        else:
            raise ValueError(f"{path}: no digit to change")
        json.loads(data)  # still JSON
    else:
        i = start
        data[i] ^= 0x01
    path.write_bytes(bytes(data))
    return i


def corrupt_maps(store_dir: Path, map_ids: dict[str, str]) -> dict[str, int]:
    """Flip a byte in ``KINDS[kind]`` of map ``map_ids[kind]``; -> kind -> offset."""
    out = {}
    for kind, map_id in map_ids.items():
        out[kind] = flip_byte(Path(store_dir) / "maps" / map_id / KINDS[kind])
    return out


def report(client, map_ids: dict[str, str], healthy_id: str, image: bytes, camera: dict,
           headers: dict) -> dict:
    """What the (restarted) server says: kind -> {state, message, localize status}, plus
    ``"healthy"`` for the untouched map."""
    rows = {}
    for kind, map_id in {**map_ids, "healthy": healthy_id}.items():
        info = client.get(f"/v1/maps/{map_id}", headers=headers).json()
        r = client.post(f"/v1/maps/{map_id}/localize", headers=headers,
                        files={"image": ("q.png", image, "image/png")},
                        data={"request": json.dumps({"camera": camera})})
        rows[kind] = {"file": KINDS.get(kind, "-"), "state": info.get("state"),
                      "message": info.get("message", ""), "localize": r.status_code}
    return rows
