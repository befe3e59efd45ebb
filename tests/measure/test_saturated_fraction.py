"""refine._saturated_fraction (the share of edge points whose brighter side touches the saturation level)
against a point-by-point reference, pixels outside the image included."""

import numpy as np

from fusedge.edges2d.subpixel import SubpixelEdges
from fusedge.measure.refine import _saturated_fraction


def _reference(image, e, reach_px=3.0):
    top = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}[image.dtype]
    H, W = image.shape[:2]
    hits = 0
    for (x, y), (nx, ny) in zip(e.uv_px, e.normal):
        for k in np.arange(1.0, reach_px + 0.5):
            c, r = int(np.rint(x + k * nx)), int(np.rint(y + k * ny))
            if 0 <= c < W and 0 <= r < H and image[r, c] >= top:
                hits += 1
                break
    return hits / len(e)


def test_saturated_fraction_matches_the_point_by_point_reference():
    rng = np.random.default_rng(3)
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        img = rng.integers(0, top, (60, 80)).astype(dtype)
        img[20:40, 25:45] = top  # a saturated patch; points around it and beyond the image's border
        n = 800
        uv = np.column_stack([rng.uniform(-4, 84, n), rng.uniform(-4, 64, n)])
        th = rng.uniform(0, 2 * np.pi, n)
        e = SubpixelEdges(uv, np.column_stack([np.cos(th), np.sin(th)]), np.ones(n))
        got = _saturated_fraction(img, e)
        assert got == _reference(img, e)
        assert 0.02 < got < 0.5  # the patch is reached, not everywhere
