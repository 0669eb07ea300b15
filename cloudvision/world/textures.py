"""Surface textures from real photographs (the images scikit-image ships) and their lookup.

The atlas is ``(K, S, S, 3) uint8``: K square tiles, each a random crop of one photograph,
resized to S x S (grey images are tinted). A material picks a tile and a colour gain. Lookup is
bilinear inside a tile with wrap-around (surfaces repeat the tile every ``tile`` metres) over a
mip-map pyramid (trilinear between the two nearest levels, chosen from the pixel footprint) so
distant surfaces do not alias.
"""
from __future__ import annotations

import numpy as np

# photograph -> surface pools it may be used for
SOURCES: dict[str, tuple[str, ...]] = {
    "brick": ("wall", "floor", "pillar"),
    "gravel": ("wall", "floor", "ceiling", "pillar"),
    "grass": ("floor", "wall"),
    "moon": ("ceiling", "wall"),
    "camera": ("poster", "furniture"),
    "coins": ("furniture", "poster"),
    "text": ("poster",),
    "page": ("poster", "wall"),
    "astronaut": ("poster", "furniture"),
    "coffee": ("poster", "furniture"),
    "chelsea": ("poster",),
    "rocket": ("poster", "furniture"),
    "hubble_deep_field": ("poster", "furniture"),
    "immunohistochemistry": ("furniture", "wall", "door"),
    "retina": ("poster", "furniture"),
    "colorwheel": ("poster",),
    "cell": ("wall", "ceiling", "door"),
    "cat": ("poster",),
}
CROPS_PER_SOURCE = 2          # different crops of the same photograph
SURFACES = ("wall", "floor", "ceiling", "pillar", "poster", "furniture", "door")
TINTABLE = {"wall", "floor", "ceiling", "pillar", "furniture", "door"}


def _load_rgb(name: str) -> np.ndarray:
    import skimage.data

    im = getattr(skimage.data, name)()
    if im.dtype == bool:
        im = im.astype(np.uint8) * 255
    if im.ndim == 2:
        im = np.repeat(im[..., None], 3, axis=2)
    return np.ascontiguousarray(im[..., :3].astype(np.uint8))


def build_atlas(rng: np.random.Generator, size: int = 256) -> tuple[np.ndarray, list[dict]]:
    """-> atlas (K, size, size, 3) uint8 and one info dict per tile
    (``source``, ``crop`` (y, x, side) in the source image, ``pools``)."""
    import cv2

    tiles, info = [], []
    for name, pools in SOURCES.items():
        im = _load_rgb(name)
        h, w = im.shape[:2]
        for k in range(CROPS_PER_SOURCE):
            side = int(min(h, w) * (1.0 if k == 0 else rng.uniform(0.5, 0.8)))
            y = int(rng.integers(0, h - side + 1))
            x = int(rng.integers(0, w - side + 1))
            crop = im[y:y + side, x:x + side]
            if name == "brick":             # the photograph's courses run vertically
                crop = np.rot90(crop)
            if "poster" not in pools:      # posters keep their framing; textures may be flipped
                if rng.random() < 0.5:
                    crop = crop[:, ::-1]
            tiles.append(cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA))
            info.append({"source": name, "crop": [y, x, side], "pools": list(pools)})
    return np.stack(tiles), info


def pick_material(rng: np.random.Generator, info: list[dict], surface: str) -> tuple[int, np.ndarray]:
    """-> (tile index, colour gain (3,) float32) for a surface of kind ``surface``."""
    if surface not in SURFACES:
        raise ValueError(f"unknown surface {surface!r}; valid: {list(SURFACES)}")
    cand = [i for i, t in enumerate(info) if surface in t["pools"]]
    tile = int(cand[int(rng.integers(len(cand)))])
    gray = info[tile]["source"] in ("brick", "gravel", "grass", "moon", "camera", "coins", "text",
                                    "page", "cell")
    if surface in TINTABLE and gray:
        hue = rng.uniform(0.55, 1.15, size=3)
        gain = hue / hue.max() * rng.uniform(0.7, 1.0)
    else:
        gain = rng.uniform(0.85, 1.1, size=3)
    if surface == "ceiling":
        gain = 0.5 + 0.5 * gain
    return tile, gain.astype(np.float32)


class TextureSampler:
    """Trilinear texture lookup in a (K, S, S, 3) uint8 atlas, returning linear albedo."""

    def __init__(self, atlas: np.ndarray, levels: int = 6):
        import cv2

        atlas = np.asarray(atlas)
        if atlas.ndim != 4 or atlas.shape[3] != 3 or atlas.shape[1] != atlas.shape[2] or atlas.dtype != np.uint8:
            raise ValueError(f"atlas must be (K, S, S, 3) uint8, got {atlas.shape} {atlas.dtype}")
        self.size = atlas.shape[1]
        lin = (atlas.astype(np.float32) / 255.0) ** 2.2
        self.levels = [lin]
        while len(self.levels) < levels and self.levels[-1].shape[1] >= 8:
            prev = self.levels[-1]
            self.levels.append(np.stack([cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2),
                                                    interpolation=cv2.INTER_AREA) for t in prev]))

    def _bilinear(self, level: int, tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        tex = self.levels[level]
        s = tex.shape[1]
        flat = tex.reshape(-1, 3)
        x, y = u * s - 0.5, v * s - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.astype(np.int64) % s, y0.astype(np.int64) % s
        x1, y1 = (x0 + 1) % s, (y0 + 1) % s
        base = tile.astype(np.int64) * (s * s)
        c00, c01 = flat[base + y0 * s + x0], flat[base + y0 * s + x1]
        c10, c11 = flat[base + y1 * s + x0], flat[base + y1 * s + x1]
        return (c00 * (1 - fx) + c01 * fx) * (1 - fy) + (c10 * (1 - fx) + c11 * fx) * fy

    def sample(self, tile: np.ndarray, u: np.ndarray, v: np.ndarray, texels: np.ndarray | None = None) -> np.ndarray:
        """tile (N,) int, u, v (N,) float in tile units (1.0 = one repeat), texels (N,) the
        pixel footprint in level-0 texels (None: level 0) -> (N, 3) float32 linear albedo."""
        u = np.asarray(u, np.float64)
        v = np.asarray(v, np.float64)
        if texels is None:
            return self._bilinear(0, tile, u, v).astype(np.float32)
        lod = np.clip(np.log2(np.maximum(texels, 1e-6)), 0.0, len(self.levels) - 1.0)
        lo = np.floor(lod).astype(np.int64)
        out = np.empty((len(u), 3), np.float64)
        for lv in np.unique(lo):
            m = lo == lv
            a = (lod[m] - lv)[:, None]
            c = self._bilinear(int(lv), tile[m], u[m], v[m])
            if lv + 1 < len(self.levels):
                c = c * (1 - a) + self._bilinear(int(lv) + 1, tile[m], u[m], v[m]) * a
            out[m] = c
        return out.astype(np.float32)
