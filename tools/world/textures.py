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
            tile = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
            if "poster" not in pools:
                tile = make_seamless(tile)
            tiles.append(tile)
            info.append({"source": name, "crop": [y, x, side], "pools": list(pools)})
    return np.stack(tiles), info


def make_seamless(tile: np.ndarray) -> np.ndarray:
    """(S, S, 3) uint8 -> a tile that wraps without seams: the borders are taken from the
    tile shifted by half its size (whose edges meet continuously), cross-faded into the
    original towards the centre."""
    S = tile.shape[0]
    shifted = np.roll(tile, (S // 2, S // 2), axis=(0, 1)).astype(np.float32)
    r = np.abs(np.arange(S) - (S - 1) / 2) / ((S - 1) / 2)           # 0 centre .. 1 edge
    edge = np.clip((np.maximum(r[:, None], r[None, :]) - 0.55) / 0.4, 0.0, 1.0)[..., None]
    out = tile.astype(np.float32) * (1 - edge) + shifted * edge
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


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

        # all levels in one flat buffer: level l of tile k starts at offset[l] + k * s_l^2
        self._sizes = np.array([lv.shape[1] for lv in self.levels], np.int64)
        counts = np.array([lv.shape[1] * lv.shape[2] * lv.shape[0] for lv in self.levels], np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._flat = np.concatenate([lv.reshape(-1, 3) for lv in self.levels])

    def _bilinear(self, level: np.ndarray, tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear lookup with wrap-around at per-sample mip ``level`` (N,) int64."""
        s = self._sizes[level]
        sf = s.astype(np.float32)
        x, y = u * sf - 0.5, v * sf - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = np.mod(x0.astype(np.int64), s), np.mod(y0.astype(np.int64), s)
        x1, y1 = x0 + 1, y0 + 1
        x1[x1 == s] = 0
        y1[y1 == s] = 0
        base = self._offsets[level] + tile.astype(np.int64) * s * s
        r0, r1 = base + y0 * s, base + y1 * s
        flat = self._flat
        tk = np.take                                  # much faster than fancy indexing
        top = tk(flat, r0 + x0, axis=0) * (1 - fx) + tk(flat, r0 + x1, axis=0) * fx
        bot = tk(flat, r1 + x0, axis=0) * (1 - fx) + tk(flat, r1 + x1, axis=0) * fx
        return top * (1 - fy) + bot * fy

    def sample(self, tile: np.ndarray, u: np.ndarray, v: np.ndarray, texels: np.ndarray | None = None) -> np.ndarray:
        """tile (N,) int, u, v (N,) float in tile units (1.0 = one repeat), texels (N,) the
        pixel footprint in level-0 texels (None: level 0) -> (N, 3) float32 linear albedo."""
        tile = np.asarray(tile, np.int64)
        # wrap first so float32 keeps sub-texel precision far from the origin
        u = np.mod(np.asarray(u, np.float64), 1.0).astype(np.float32)
        v = np.mod(np.asarray(v, np.float64), 1.0).astype(np.float32)
        if texels is None:
            return self._bilinear(np.zeros(len(u), np.int64), tile, u, v).astype(np.float32)
        top = len(self.levels) - 1
        lod = np.clip(np.log2(np.maximum(np.asarray(texels, np.float32), 1e-6)), 0.0, float(top))
        lo = np.minimum(lod.astype(np.int64), top)
        a = (lod - lo)[:, None].astype(np.float32)
        c = self._bilinear(lo, tile, u, v)
        c = c * (1 - a) + self._bilinear(np.minimum(lo + 1, top), tile, u, v) * a
        return c.astype(np.float32)
