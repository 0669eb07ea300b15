"""Maps, query images and hostile payloads for the reliability runs."""
from __future__ import annotations

import io
import struct
import zipfile
import zlib
from functools import lru_cache
from pathlib import Path

import numpy as np

TOY = {"num_points": 2000, "num_images": 8, "width": 160, "height": 120}


def make_archive(folder: Path, seed: int = 0, **toy) -> Path:
    """A valid map archive (format v1) of ``make_toy_map`` -> path of the .zip."""
    from cloudvision_vps.mapstore.format import pack_map, write_map
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    m = make_toy_map(seed=seed, **{**TOY, **toy})
    write_map(m, folder / f"toy{seed}-map")
    return pack_map(folder / f"toy{seed}-map", folder / f"toy{seed}.zip")


@lru_cache(maxsize=4)
def query(seed: int = 0) -> tuple[bytes, dict]:
    """(PNG bytes, camera dict) of a query: database image 1 of the toy map ``seed``."""
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    im = make_toy_map(seed=seed, **TOY).images[1]
    return im.data, im.camera.to_dict()


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def png_bomb(width: int = 30000, height: int = 30000, payload_mb: int = 64) -> bytes:
    """A well-formed PNG declaring ``width`` x ``height`` RGB pixels whose IDAT inflates to
    ``payload_mb`` MB of zeros (the start of the declared image): a decompression bomb."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compressobj(9)
    zeros = bytes(1 << 20)
    body = b"".join(idat.compress(zeros) for _ in range(payload_mb)) + idat.flush()
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", body)
            + png_chunk(b"IEND", b""))


def jpeg_of(png: bytes) -> bytes:
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def bmp_of(png: bytes) -> bytes:
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    ok, buf = cv2.imencode(".bmp", img)
    assert ok
    return buf.tobytes()


# ------------------------------------------------------------------ hostile archives
def _copy_entries(archive: Path, zf: zipfile.ZipFile) -> None:
    with zipfile.ZipFile(archive) as src:
        for info in src.infolist():
            zf.writestr(info, src.read(info))


def zip_slip(archive: Path, entry: str) -> bytes:
    """A valid map archive plus one entry named ``entry`` (e.g. ``../../evil.txt``)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        _copy_entries(archive, zf)
        zf.writestr(zipfile.ZipInfo(entry), b"owned")
    return buf.getvalue()


def zip_symlink(archive: Path, entry: str = "images/link", target: str = "/etc/passwd") -> bytes:
    """A valid map archive plus a symbolic-link entry pointing at ``target``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        _copy_entries(archive, zf)
        info = zipfile.ZipInfo(entry)
        info.create_system = 3
        info.external_attr = (0o120777 << 16)
        zf.writestr(info, target)
    return buf.getvalue()


def zip_bomb(archive: Path, inflated_mb: int = 512) -> bytes:
    """A valid map's entries where ``points.npy`` is replaced by ``inflated_mb`` MB of zeros,
    deflated (about 1000:1)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(buf, "w") as zf:
        for info in src.infolist():
            if info.filename != "points.npy":
                zf.writestr(info, src.read(info))
        info = zipfile.ZipInfo("points.npy")
        info.compress_type = zipfile.ZIP_DEFLATED
        with zf.open(info, "w") as out:
            chunk = bytes(1 << 20)
            for _ in range(inflated_mb):
                out.write(chunk)
    return buf.getvalue()
