"""PreparedMap: everything the engine precomputes for a map, saved beside it.

Folder layout (arrays as ``.npy``, memory-mapped on load):

    prepared.json          version, image names/cameras/poses, model info, build options
    points.npy             (N, 3) float32 map points
    descriptors.npy        (M, D) float32 global descriptors (unit norm)
    index.faiss            FAISS index over them
    ref_indptr.npy         (M + 1,) int64 CSR over images of the cached point samples
    ref_point_ids.npy      (R,) int32
    ref_features_<l>.npy   (R, C_l) float16, one file per level (finest = 0)
    ref_conf.npy           (R, L) float16
    kp_indptr.npy          (M + 1,) int64 CSR over images of the lifted keypoints
    kp_xyz.npy             (K, 3) float32
    kp_desc.npy            (K, B) uint8 (ORB) or float32 (SIFT)

Maps prepared by engines before 2026-12-17 may also hold ``bow_*.npy`` (a keypoint bag of
words, since removed: it beat the noise on no benchmark, server/engine/README.md
"Ablation"); they are left alone and not read.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .init import Keypoints3D
from .retrieve import CameraCentres, read_index, write_index

VERSION = 1
MANIFEST = "prepared.json"

#: Settings recorded in ``PreparedMap.info`` at ingest that a query must share with the map:
#: they make the features the query is compared with (the cached dense features, the FAISS
#: index of global descriptors, the lifted keypoints' descriptors). A model is named by its
#: file name and identified by the SHA-256 of the file, so two models under one name (an
#: upgraded default, another file at the same path) differ too.
MUST_MATCH = ("dense_features", "dense_features_sha256", "dense_max_side",
              "global_descriptor", "global_descriptor_sha256", "retrieval_max_side",
              "keypoints", "keypoint_max_side")
#: Recorded for provenance, not compared: they shape only the map side (how many points and
#: keypoints per image were cached, the index structure, the sampling
#: seed), and the query reads them from the map, so a server configured otherwise still uses
#: the map as it was prepared. Since 2026-12-17 only ``num_keypoints`` and ``index_type`` are
#: engine keys; the others are ``ingest``'s constants, recorded with the same names and values
#: as before (a map prepared earlier, or with other values, loads and is used the same way).
#: ``fuse_ray_deg`` / ``fuse_scale`` (since 2026-12-18): the multi-view reference features; a
#: map prepared before them holds each image's own samples and is used as it is (prepare it
#: again to get them).
MAP_ONLY = ("num_keypoints", "max_points_per_image", "index_type", "ivf_nlist",
            "pq_m", "seed", "fuse_ray_deg", "fuse_scale")


def incompatibilities(info: dict, engine: dict) -> dict:
    """{key: (prepared, engine)} for each ``MUST_MATCH`` key recorded in both ``info`` (a
    map's) and ``engine`` (what this engine would record) whose values differ. A key a map
    lacks (prepared before it was recorded) is not compared."""
    return {k: (info[k], engine[k]) for k in MUST_MATCH
            if k in info and k in engine and info[k] != engine[k]}


@dataclass
class PreparedMap:
    names: list[str]
    cameras: list[Camera]
    T_map_cam: list[Pose]
    points: np.ndarray
    descriptors: np.ndarray
    index: object
    strides: tuple[int, ...]
    ref_indptr: np.ndarray
    ref_point_ids: np.ndarray
    ref_features: list
    ref_conf: np.ndarray
    kp_indptr: np.ndarray
    kp_xyz: np.ndarray
    kp_desc: np.ndarray
    info: dict = field(default_factory=dict)
    #: camera centres and axes of ``T_map_cam`` as arrays (pose-based reference search)
    camera_centres: CameraCentres = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.camera_centres = CameraCentres.from_poses(self.T_map_cam)

    @property
    def num_images(self) -> int:
        return len(self.names)

    def keypoints(self, i: int) -> Keypoints3D:
        a, b = int(self.kp_indptr[i]), int(self.kp_indptr[i + 1])
        return Keypoints3D(self.kp_xyz[a:b], self.kp_desc[a:b])

    def check(self) -> None:
        """Consistency of the arrays (raises ValueError naming the field)."""
        m = len(self.names)
        if not (len(self.cameras) == len(self.T_map_cam) == m):
            raise ValueError("PreparedMap: names, cameras and T_map_cam differ in length")
        for key, arr, rows in (("descriptors", self.descriptors, m),
                               ("ref_indptr", self.ref_indptr, m + 1),
                               ("kp_indptr", self.kp_indptr, m + 1)):
            if len(arr) != rows:
                raise ValueError(f"PreparedMap.{key} has {len(arr)} rows, expected {rows}")
        r = int(self.ref_indptr[-1]) if m else 0
        if len(self.ref_point_ids) != r or len(self.ref_conf) != r:
            raise ValueError(f"PreparedMap: ref_point_ids/ref_conf must have {r} rows")
        if len(self.ref_features) != len(self.strides):
            raise ValueError("PreparedMap: one ref_features array per stride expected")
        for lvl, f in enumerate(self.ref_features):
            if len(f) != r:
                raise ValueError(f"PreparedMap.ref_features[{lvl}] has {len(f)} rows, expected {r}")
        if r and int(np.max(self.ref_point_ids)) >= len(self.points):
            raise ValueError("PreparedMap.ref_point_ids point past the map points")
        k = int(self.kp_indptr[-1]) if m else 0
        if len(self.kp_xyz) != k or len(self.kp_desc) != k:
            raise ValueError(f"PreparedMap: kp_xyz/kp_desc must have {k} rows")

    # ------------------------------------------------------------------ persistence
    def save(self, folder: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write to ``folder`` atomically (temporary sibling folder, then rename)."""
        self.check()
        dest = Path(folder)
        if dest.exists() and not overwrite:
            raise FileExistsError(f"{dest} exists (pass overwrite=True)")
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
        try:
            arrays = {
                "points": np.asarray(self.points, np.float32),
                "descriptors": np.asarray(self.descriptors, np.float32),
                "ref_indptr": np.asarray(self.ref_indptr, np.int64),
                "ref_point_ids": np.asarray(self.ref_point_ids, np.int32),
                "ref_conf": np.asarray(self.ref_conf, np.float16),
                "kp_indptr": np.asarray(self.kp_indptr, np.int64),
                "kp_xyz": np.asarray(self.kp_xyz, np.float32),
                "kp_desc": np.asarray(self.kp_desc),
            }
            for lvl, f in enumerate(self.ref_features):
                arrays[f"ref_features_{lvl}"] = np.asarray(f, np.float16)
            for key, arr in arrays.items():
                np.save(tmp / f"{key}.npy", arr)
            write_index(self.index, tmp / "index.faiss")
            doc = {
                "version": VERSION,
                "names": self.names,
                "cameras": [c.to_dict() for c in self.cameras],
                "T_map_cam": [T.matrix()[:3].tolist() for T in self.T_map_cam],
                "strides": list(self.strides),
                "info": self.info,
            }
            (tmp / MANIFEST).write_text(json.dumps(doc, indent=1))
            if dest.exists():
                shutil.rmtree(dest)
            os.replace(tmp, dest)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return dest

    @classmethod
    def load(cls, folder: str | os.PathLike, mmap: bool = True) -> "PreparedMap":
        """Read a saved PreparedMap; arrays are memory-mapped unless ``mmap=False``."""
        root = Path(folder)
        try:
            doc = json.loads((root / MANIFEST).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{root / MANIFEST}: not a prepared map folder") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{root / MANIFEST}: invalid JSON ({exc})") from None
        if doc.get("version") != VERSION:
            raise ValueError(f"{root / MANIFEST}: version {doc.get('version')!r}, expected {VERSION}")
        mode = "r" if mmap else None

        def arr(name: str) -> np.ndarray:
            path = root / f"{name}.npy"
            try:
                return np.load(path, mmap_mode=mode, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{path}: cannot read ({exc})") from None

        strides = tuple(int(s) for s in doc["strides"])
        pm = cls(
            names=list(doc["names"]),
            cameras=[Camera.from_dict(c) for c in doc["cameras"]],
            T_map_cam=[Pose.from_matrix(np.asarray(T)) for T in doc["T_map_cam"]],
            points=arr("points"),
            descriptors=np.asarray(arr("descriptors")),
            index=read_index(root / "index.faiss"),
            strides=strides,
            ref_indptr=np.asarray(arr("ref_indptr")),
            ref_point_ids=arr("ref_point_ids"),
            ref_features=[arr(f"ref_features_{lvl}") for lvl in range(len(strides))],
            ref_conf=arr("ref_conf"),
            kp_indptr=np.asarray(arr("kp_indptr")),
            kp_xyz=arr("kp_xyz"),
            kp_desc=arr("kp_desc"),
            info=dict(doc.get("info", {})),
        )
        pm.check()
        return pm
