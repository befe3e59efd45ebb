"""The stripe-end model at a rim that cuts a thick sheet's band obliquely, against analytic truth.

A real sheet of light has a thickness: on the top face it lights a band (here sigma 1.2 px across
the stripe), and a rim that crosses the stripe at a slant cuts that band at a slant, so the last
columns before the end keep only the band's face side.  The end of the stripe is where the rim
line crosses the band's centre line (the laser plane the pipeline triangulates with): that point
is known exactly here.  ``stripe_ends`` (ends11) takes the stripe's row at the end from the
segment's columns 6-40 inward, not from the cut columns' centres, which lean toward the face.
"""

import cv2
import numpy as np
import pytest

from fusedge.reconstruct.laser.stripes import extract_stripe

SS = 8  # supersampling of the analytic image


def _band_image(angle_deg: float, side: int, *, sigma_px=1.2, slope=0.04, peak=180.0, psf_px=0.6,
                size=(240, 120), c_end=150.3, r_end=60.4):
    """A stripe (a Gaussian band across the rows, centre line ``r = r_end + slope (c - c_end)``)
    lit on the face side of a straight rim through (c_end, r_end) at ``angle_deg`` to the stripe;
    the face is toward -x. ``side`` +1 / -1: the rim leans one way or the other. Area-integrated
    (``SS`` x ``SS`` samples a pixel), blurred by a Gaussian PSF, background 12, 8 bit."""
    w, h = size
    off = (np.arange(SS) + 0.5) / SS - 0.5
    c = (np.arange(w)[:, None] + off[None, :]).ravel()
    r = (np.arange(h)[:, None] + off[None, :]).ravel()
    C, R = np.meshgrid(c, r)
    centre = r_end + slope * (C - c_end)
    band = np.exp(-0.5 * ((R - centre) / sigma_px) ** 2)
    # the rim: through (c_end, r_end), direction (cos a, side sin a) in (col, row); the face is the
    # half-plane containing the stripe's start (-x)
    a = np.radians(angle_deg)
    n = np.array([side * np.sin(a), -np.cos(a)])  # normal to the rim line
    s = (C - c_end) * n[0] + (R - r_end) * n[1]
    ref = (0.0 - c_end) * n[0] + (r_end - r_end) * n[1]
    face = np.sign(s) == np.sign(ref)
    face &= C > 30.0  # the stripe's other end: far away
    img = (peak * band * face).reshape(h, SS, w, SS).mean(axis=(1, 3))
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), psf_px)
    return np.clip(np.rint(img + 12.0), 0, 255).astype(np.uint8), (c_end, r_end + 0.0)


@pytest.mark.parametrize("angle_deg", [30.0, 45.0, 60.0, 90.0])
@pytest.mark.parametrize("side", [1, -1])
def test_end_at_an_oblique_rim_is_where_the_rim_crosses_the_band_centre(angle_deg, side):
    # Truth: the rim line meets the band's centre line at (150.3, 60.4) px. Measured with the row
    # from the inner columns' line (6-40): column errors -0.042..+0.037 px, row errors
    # -0.001..+0.002 px over the angles and sides (noise-free). Bounds: 0.1 px in column (0.04 mm
    # on the independent renderer's block) and in row (0.1 px moves a triangulated end ~0.05 mm
    # along the scan). Before (the cut columns' own centres continued outward): rows 0.56-0.98 px
    # off at 30-60 deg, columns up to 0.40 px, the sign of the row error set by the rim's lean.
    img, (ce, re) = _band_image(angle_deg, side)
    ends = extract_stripe(img, end_model=True).end_uv_px
    assert ends is not None and len(ends)
    j = int(np.argmin(np.hypot(ends[:, 0] - ce, ends[:, 1] - re)))
    dc, dr = ends[j, 0] - ce, ends[j, 1] - re
    assert abs(dc) < 0.1, (dc, dr)
    assert abs(dr) < 0.1, (dc, dr)
