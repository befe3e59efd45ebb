"""Fringe frames from a 12-bit camera in 16-bit files: where they saturate, and the refusal that says
how to read them.

A Mono12 camera's frames come as 16-bit files, either shifted left by 4 (values 0 .. 65520 in steps of
16) or not (0 .. 4095). Shifted, a saturated pixel reads 65520 and never the container's 65535: the
saturation level is the largest multiple of the frames' own quantisation step. Not shifted, the
default ``--min-modulation`` (8-bit scale, x 257 for 16-bit files) is 16 x too high, and the refusal
says so with the value to give.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fusedge.errors import NothingFoundError
from fusedge.jobs.fringe import reconstruct_fringe_files
from fusedge.reconstruct.fringe.pipeline import file_levels
from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation


def _rec(d, **kw) -> dict:
    return reconstruct_fringe_files(d, d / "FRINGE.json", None, **kw)["stats"]


def _scene(tmp_path, name, to_frame):
    """The simulator's scene (seed 0, 320 x 240 at 0.1 mm/px), its frames through ``to_frame``."""
    d = tmp_path / name
    write_fringe_simulation(simulate_fringe(0, image_size=(320, 240), mm_per_px=0.1), d)
    for f in sorted(d.glob("p*_s*.png")):
        cv2.imwrite(str(f), to_frame(cv2.imread(str(f), cv2.IMREAD_UNCHANGED)))
    return d


def _bright(v8):
    """The 8-bit frames 1.4 x brighter, clipped at 255 (a third of the pixels saturate in some frame)."""
    return np.clip(np.round(v8 * 1.4), 0, 255).astype(np.uint8)


def _twelve_bit(v8):
    return np.round(_bright(v8).astype(np.float64) * 4095 / 255).astype(np.uint16)


def test_file_levels_reads_the_saturation_level_from_the_quantisation_step():
    rng = np.random.default_rng(0)
    v = rng.integers(0, 4096, (64, 64)).astype(np.uint16)
    assert file_levels(np.uint16, v * 16) == (65520.0, 257.0)        # 12-bit shifted by 4
    assert file_levels(np.uint16, (v % 256) * 257) == (65535.0, 257.0)  # 8-bit scaled to 16
    assert file_levels(np.uint16, v * 16 + 7) == (65527.0, 257.0)    # the same with an offset of 7
    assert file_levels(np.uint16, v * 16 + rng.integers(0, 16, v.shape).astype(np.uint16)) == (65535.0, 257.0)
    assert file_levels(np.uint16) == (65535.0, 257.0)                 # no frame: the container's
    assert file_levels(np.uint8, v % 256) == (255.0, 1.0)


def test_twelve_bit_frames_shifted_by_4_saturate_where_the_8_bit_ones_do(tmp_path):
    """The same frames as 8-bit and as 12-bit << 4: the same pixels saturated (255 <-> 4095 x 16) and
    recovered, within the few the 12-bit rounding decides otherwise (measured: 16 / 33297 against
    15 / 33306); with the container's 65535 as the level (before) none was seen."""
    r8 = _rec(_scene(tmp_path, "s8", _bright))
    r12 = _rec(_scene(tmp_path, "s12", lambda v: _twelve_bit(v) * 16))
    assert r8["n_recovered"] > 30000
    assert abs(r12["n_recovered"] - r8["n_recovered"]) <= 0.001 * r8["n_recovered"]
    assert abs(r12["n_saturated"] - r8["n_saturated"]) <= 3
    assert abs(r12["n_points"] - r8["n_points"]) <= 0.001 * r8["n_points"]


def test_unshifted_twelve_bit_frames_refused_with_the_modulation_to_give(tmp_path):
    """12-bit values in 16-bit files (x 16 of the 8-bit frames: 0 .. 3200): the default threshold is
    6 x 257 = 1542 grey levels, beyond every pixel's modulation -> refused, and the reason says what
    to give; with it the frames reconstruct as the 8-bit ones (within 2 % of their points)."""
    d = _scene(tmp_path, "s12n", lambda v: v.astype(np.uint16) * 16)
    with pytest.raises(NothingFoundError, match=r"12-bit data\?.*give --min-modulation 0\.37"):
        _rec(d)
    n8 = _rec(_scene(tmp_path, "s8", lambda v: v))["n_points"]
    n12 = _rec(d, min_modulation=0.37)["n_points"]
    assert abs(n12 - n8) <= 0.02 * n8
