"""`fusedge fuse` on the real range/intensity pairs in ../shared/data (cluttered scenes).

None of them is a block with four painted shapes, so the fusion must complete automatically by
itself (corner path or the edge-based fallback). All three pairs are documented as pixel-registered
(identity affine); Middlebury's depth is its ground-truth disparity, so its depth discontinuities
are exact ground truth for precision / recall of the edges labelled ``both``.
"""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fusedge.fuse.affine import map_points
from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps


def _corners_shift(A, w, h):
    box = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
    return np.linalg.norm(map_points(A, box) - box, axis=1).max()


def _both_on_intensity(res, tol=2.0):
    both = res.fused_points_px[res.fused_labels == 2]
    d, _ = cKDTree(res.intensity_edges.points_px).query(both)
    return both, float(np.mean(d <= tol))


def test_middlebury_precision_recall(shared_data):
    d = shared_data / "middlebury_motorcycle_quarter"
    disp = np.load(d / "motorcycle_disp.npz")["arr_0"].astype(np.float64)
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(disp), 193.001 * 994.978 / (disp + 31.086), np.nan)  # SOURCE.md
    from fusedge.io import read_image

    img = read_image(d / "motorcycle_left.png")
    # depth discontinuities of >= 40 mm: the LoG threshold and the truth use the same step
    res = fuse_edge_maps(depth, img, options=FusionOptions(min_step_mm=40.0))
    # the disparity is the left view's: the true affine is the identity, and it is trusted
    assert _corners_shift(res.affine, img.shape[1], img.shape[0]) < 2.0
    assert res.verdict == "ok"
    gt = np.zeros(depth.shape, bool)
    with np.errstate(invalid="ignore"):
        gt[:, 1:-1] |= np.nan_to_num(np.abs(depth[:, 2:] - depth[:, :-2])) >= 40.0
        gt[1:-1, :] |= np.nan_to_num(np.abs(depth[2:, :] - depth[:-2, :])) >= 40.0
    gp = np.column_stack(np.nonzero(gt)[::-1]).astype(float)
    both, on_int = _both_on_intensity(res)
    precision = float(np.mean(cKDTree(gp).query(both)[0] <= 2.0))
    recall = float(np.mean(cKDTree(both).query(gp)[0] <= 2.0))
    print(f"middlebury: path {res.path}, both {len(both)}, precision {precision:.3f}, recall {recall:.3f}")
    # measured 0.889 / 0.886 (docs/fuse.md; 0.887 / 0.878 before the trust score), deterministic
    assert precision >= 0.88 and recall >= 0.88
    assert on_int == 1.0   # 'both' means an intensity edge within 2 px, by construction


@pytest.mark.parametrize("frame", ["frame_20121214T142255.814212"])
def test_pcl_kinect_completes(shared_data, cli, tmp_path, frame):
    d = shared_data / "pcl_kinect_rgbd"
    code, out, err = cli("fuse", "--range", d / f"{frame}_depth.tiff", "--depth-scale", "1",
                         "--intensity", d / f"{frame}_rgb.tiff", "--out", tmp_path, "--json")
    assert code == 0, err
    r = json.loads(out)
    A = np.array(r["affine_range_to_intensity"])
    # documented as registered; the fusion finds scale ~0.98 and a shift of several px (the scene's
    # few depth edges, fattened by the structured-light sensor, pin it down only that well), and
    # says so: every test point (centre, four points inset 15 %) within 4 px of the identity, or a
    # verdict that is not ok (issue 11)
    P = np.array([[319.5, 239.5], [95.85, 71.85], [543.15, 71.85], [543.15, 407.15], [95.85, 407.15]])
    moved = np.linalg.norm(map_points(A, P) - P, axis=1).max()
    assert r["verdict"] != "ok" or moved <= 4.0
    assert _corners_shift(A, 640, 480) < 20.0
    e = r["edges"]
    assert e["both"] > 0.3 * (e["both"] + e["range_only"])
    assert (tmp_path / "fused.png").is_file() and (tmp_path / "fused_edges.npz").is_file()
    # the cloud + 3x4 P path on the same frame: the PCD is the back-projected depth TIFF (fx = fy =
    # 525, cx = 320, cy = 240, SOURCE.md), so projecting it with P = K [I | 0] must give the same
    # range map and the same fusion (within 1 px at the image corners; pixel rounding of the
    # projection differs)
    (tmp_path / "P.json").write_text(json.dumps({"P": [[525, 0, 320, 0], [0, 525, 240, 0], [0, 0, 1, 0]],
                                                 "image_size": [640, 480]}))
    code, out, err = cli("fuse", "--cloud", d / f"{frame}.pcd", "--cloud-scale", "1000", "--calib",
                         tmp_path / "P.json", "--intensity", d / f"{frame}_rgb.tiff", "--out",
                         tmp_path / "c", "--json")
    assert code == 0, err
    Ac = np.array(json.loads(out)["affine_range_to_intensity"])
    box = np.array([[0, 0], [639, 0], [639, 479], [0, 479]], float)
    assert np.abs(map_points(Ac, box) - map_points(A, box)).max() < 1.0


def test_tum_completes(shared_data):
    d = shared_data / "tum_rgbd_open3d"
    from fusedge.io import read_image, read_range_image

    depth = read_range_image(d / "TUM_depth.png", depth_scale_mm_per_count=0.2)   # 5000 / m
    img = read_image(d / "TUM_color.png")
    res = fuse_edge_maps(depth, img)
    # pre-registered by the OpenNI driver (SOURCE.md) with the factory calibration, which is a
    # reference, not ground truth: the fusion finds a 0.4 % smaller scale (3.3 px at the far image
    # corner, ~0.5 px at the centre); accept a near-identity within 5 px at the image corners
    assert _corners_shift(res.affine, 640, 480) < 5.0
    P = np.array([[319.5, 239.5], [95.85, 71.85], [543.15, 71.85], [543.15, 407.15], [95.85, 407.15]])
    assert res.verdict != "ok" or np.linalg.norm(map_points(res.affine, P) - P, axis=1).max() <= 4.0
    both, on_int = _both_on_intensity(res)
    c = res.counts()
    assert on_int == 1.0 and c["both"] > 0.5 * (c["both"] + c["range_only"])


def test_unrelated_pair_is_not_ok(shared_data):
    # the TUM depth map against the coins photo: any map found is chance agreement (issue 11: it
    # used to exit 0 with a confident scale-0.6, 9-degree map)
    from fusedge.io import read_image, read_range_image

    depth = read_range_image(shared_data / "tum_rgbd_open3d" / "TUM_depth.png", depth_scale_mm_per_count=0.2)
    res = fuse_edge_maps(depth, read_image(shared_data / "skimage_coins" / "coins.png"))
    assert res.verdict != "ok"
