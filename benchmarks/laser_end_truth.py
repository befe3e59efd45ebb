"""Where the pipeline's own stripe points and stripe ends lie against a renderer's truth, per view (ends11).

    nice .venv/bin/python benchmarks/laser_end_truth.py --render-clean DIR   # the controlled scan
    nice .venv/bin/python benchmarks/laser_end_truth.py SCAN [VIEW ...]      # points and ends
    nice .venv/bin/python benchmarks/laser_end_truth.py --features SCAN [VIEW ...]  # rim features

SCAN: a scan of ``benchmarks/laser_independent.py`` (truth.json with ``T_platform_from_part``) or of
``fusedge sim laser`` (``T_world_from_block``, the block of its seed).  Each view's frames go
through the pipeline's own stripe extraction (``extract_stripes``, the end model on) and
triangulation, and are taken into the part's frame by the TRUE pose:

* points on the top face, 1 mm and more from an edge: their height error (a common offset of the
  reconstruction would show here: a point on the sheet moves in height as it moves along the scan);
* every stripe end on the top face: how far short of the true face edge it stops along its stripe,
  and that distance normal to the rim, by the side the rim faces in the view's platform frame (+y,
  -y: the scan direction; x), and the ends' height error there;
* ``--features``: ``rim_features`` of the view's top face (as the rim check fits them) against the
  true rims: each line's offset along its outward normal, the round pocket's centre offset, and the
  translation ``b`` that fits them all (what the registration inherits as ``(I - R_k) b``).

``--render-clean DIR``: the controlled scan -- the independent renderer's pocket block of scene 1
(same part and placements), noise-free (no speckle, ambient, read or shot noise, reflection),
sheet sigma 0.3 mm without defocus, 400 frames (scan step 0.52 mm).
"""
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import laser_independent as li  # noqa: E402
from fusedge.reconstruct.laser.calib import platform_frame, read_laser_calibration  # noqa: E402
from fusedge.reconstruct.laser.stripes import extract_stripes  # noqa: E402
from fusedge.reconstruct.laser.triangulation import triangulate_sheet_frames  # noqa: E402


def truth_model(d):
    """(H, height(xy part frame), [T_platform_from_part per view], circle or None) of an independent
    renderer's scan or of a ``fusedge sim laser`` scan (part frame = the block's, platform = W)."""
    truth = json.loads((d / "truth.json").read_text())
    if "block_mm" in truth:
        from fusedge.sim.block import make_block
        blk = make_block(truth["seed"])
        circ = next(((np.asarray(f.center_mm), f.radius_mm) for f in blk.features if f.center_mm is not None), None)
        return (float(blk.height_mm), blk.height_at, [np.asarray(v["T_world_from_block"]) for v in truth["views"]], circ)
    sc = next((s for s in li.SCENES if s.seed == truth["seed"]), None)
    draw = sc.draw_seed if sc is not None and sc.draw_seed is not None else {201: 1}.get(truth["seed"], truth["seed"])
    part = part_of(truth, draw)
    return part.top_mm, part.height, [np.asarray(v["T_platform_from_part"]) for v in truth["views"]], part.circle


CLEAN = dict(look=dict(peak=200.0, speckle=0.0, ghost=0.0, defocus_px=0.0, psf_sigma_px=0.45, ambient=0.0,
                       flicker=0.0, e_per_dn=1e9, read_dn=0.0, prnu=0.0),
             laser=dict(sigma0_mm=0.3, rayleigh_mm=1e5), frames=400)


def render_clean(out: Path) -> None:
    sc = li.Scene("clean: scene 1's part, noise-free, sheet 0.3 mm without defocus, 400 frames", "pockets", 201,
                  draw_seed=1, frames=CLEAN["frames"], laser=CLEAN["laser"], look=li.Look(**CLEAN["look"]))
    out.mkdir(parents=True, exist_ok=True)
    li.render_scan(sc, out)


def part_of(truth, seed_draw):
    sc = next(s for s in li.SCENES if s.seed == seed_draw)
    rng = np.random.default_rng(sc.rng_seed)
    return li.PARTS[truth["part"]](rng, 1.0)


def view_points(calib, k):
    view = calib.views[k]
    T_pc = platform_frame(calib.platform_plane_cam)
    imgs = [cv2.imread(str(f.path), cv2.IMREAD_UNCHANGED) for f in view.frames]
    sts = extract_stripes(imgs, method="gaussian", end_model=True)
    planes = [f.laser_plane_cam for f in view.frames]
    C = triangulate_sheet_frames([s.uv_px for s in sts], calib.camera, planes, T_pc)
    E = triangulate_sheet_frames([s.end_uv_px if s.end_uv_px is not None else np.zeros((0, 2)) for s in sts],
                                 calib.camera, planes, T_pc)
    R = T_pc[:3, :3]
    u = []
    for p in planes:  # the stripe direction on a horizontal face of the platform frame
        n = R @ np.asarray(p.normal)
        d = np.cross(n, [0, 0, 1.0])
        u.append(d / np.linalg.norm(d))
    fc = np.concatenate([np.full(len(x), j) for j, x in enumerate(C)])
    fe = np.concatenate([np.full(len(x), j) for j, x in enumerate(E)])
    return np.vstack(C), fc, np.vstack(E), fe, np.asarray(u)


def boundary(hfun, H, P, u, reach=4.0, ds=0.005):
    """Signed distance along +-u from P (xy) to the nearest edge of the face {h >= H - 0.3}:
    (s*, on_face) ; s* the step along u (signed) to the crossing nearest P."""
    s = np.arange(-reach, reach + ds / 2, ds)
    Q = P[:, None, :] + s[None, :, None] * u[:, None, :]
    on = hfun(Q.reshape(-1, 2)).reshape(len(P), len(s)) >= H - 0.3
    ch = np.diff(on.astype(np.int8), axis=1) != 0
    mid = 0.5 * (s[1:] + s[:-1])
    dist = np.where(ch, np.abs(mid)[None, :], np.inf)
    j = np.argmin(dist, axis=1)
    ok = np.isfinite(dist[np.arange(len(P)), j])
    return np.where(ok, mid[j], np.nan), on[:, len(s) // 2]


def main():
    d = Path(sys.argv[1])
    H, hfun, Tpps, _ = truth_model(d)
    calib = read_laser_calibration(d / "laser.json")
    views = [int(v) for v in sys.argv[2:]] or list(range(len(calib.views)))
    out = {}
    for k in views:
        Tpp = Tpps[k]
        Ti = np.linalg.inv(Tpp)
        C, fc, E, fe, U = view_points(calib, k)
        Cp = C @ Ti[:3, :3].T + Ti[:3, 3]
        Ep = E @ Ti[:3, :3].T + Ti[:3, 3]
        h = hfun
        # (a) top-face points: height error, far from (>1 mm) and near (<1 mm) an edge
        ht = h(Cp[:, :2])
        top = (ht == H) & (np.abs(Cp[:, 2] - H) < 1.0)
        # distance to the nearest edge: the face indicator on a small disk
        near = np.zeros(len(Cp), bool)
        for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
            near |= h(Cp[:, :2] + 1.0 * np.array([np.cos(a), np.sin(a)])) != H
        ez = Cp[:, 2] - H
        res = {"top_far_median_dz_mm": float(np.median(ez[top & ~near])),
               "top_far_rms_dz_mm": float(np.sqrt(np.mean(ez[top & ~near] ** 2))),
               "top_near_median_dz_mm": float(np.median(ez[top & near])), "n_top": int(top.sum())}
        # (b) ends on the top face: along the stripe to the true face edge
        Ut = U[fe] @ Ti[:3, :3].T  # the stripe direction in the part frame (xy)
        Ut2 = Ut[:, :2] / np.linalg.norm(Ut[:, :2], axis=1, keepdims=True)
        et = np.abs(Ep[:, 2] - H) < 1.0
        Ep_t, Ut_t = Ep[et], Ut2[et]
        s_star, on = boundary(h, H, Ep_t[:, :2], Ut_t)
        # signed shortfall: + where the end lies on the face (short of the edge), - beyond it
        short = np.where(on, np.abs(s_star), -np.abs(s_star))
        # the edge's normal: crossings on two lines 0.25 mm either side (perpendicular to u)
        v = np.column_stack([-Ut_t[:, 1], Ut_t[:, 0]])
        B = Ep_t[:, :2] + s_star[:, None] * Ut_t
        sa, _ = boundary(h, H, B + 0.25 * v, Ut_t, reach=1.5)
        sb, _ = boundary(h, H, B - 0.25 * v, Ut_t, reach=1.5)
        tang = (B + 0.25 * v + sa[:, None] * Ut_t) - (B - 0.25 * v + sb[:, None] * Ut_t)
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
        # outward (off the face): the side where the face is not
        probe = h(B + 0.3 * nrm) >= H - 0.3
        nrm[probe] *= -1
        sin_t = np.abs(np.einsum("ij,ij->i", nrm, Ut_t))
        good = np.isfinite(short) & (np.abs(short) < 1.5) & (sin_t > 0.3)
        # displacement of the end normal to the rim (inward + = short), in the platform frame
        dn = short * sin_t
        Rpp = Tpp[:2, :2]
        n_plat = nrm @ Rpp.T  # the rim's outward normal in view k's platform frame
        # which half along the scan (platform y): the outward normal's y sign
        ply = n_plat[:, 1]
        g = good
        res["ends_n"] = int(g.sum())
        res["ends_short_along_stripe_median_mm"] = float(np.median(short[g]))
        for nm, m in (("rim_out_plus_y", g & (ply > 0.3)), ("rim_out_minus_y", g & (ply < -0.3)),
                      ("rim_out_x", g & (np.abs(ply) <= 0.3))):
            res[nm] = {"n": int(m.sum()), "short_normal_median_mm": float(np.median(dn[m])) if m.any() else None,
                       "end_dz_median_mm": float(np.median(Ep_t[m, 2] - H)) if m.any() else None}
        # b: the translation every rim's ends ask for: n . t = dn (an end short by dn moves the rim inward by dn)
        A = n_plat[g]
        b = np.linalg.lstsq(A, dn[g], rcond=None)[0]  # rim = truth - b... (the ends place the rim at truth + (-dn) n)
        res["b_platform_xy_mm"] = (-b).tolist()  # where the ends put the rims relative to the truth
        res["ends_dz_median_mm"] = float(np.median(Ep_t[g, 2] - H))
        out[k] = res
        print(k, json.dumps(res), flush=True)
    return out




def feature_offsets(d, views=None):
    """The pipeline's rim features of each view (its own stripe points, its own platform frame)
    against the true rims: per line the signed offset along its outward normal (+ = beyond the true
    edge), per circle the centre offset; b = the translation that fits them all."""
    from fusedge.reconstruct.laser.features import rim_features
    from fusedge.reconstruct.laser.pipeline import scan_step
    H, hfun, Tpps, circle = truth_model(d)
    calib = read_laser_calibration(d / "laser.json")
    out = {}
    for k in (views if views is not None else range(len(calib.views))):
        Tpp = Tpps[k]
        Ti = np.linalg.inv(Tpp)
        C, fc, E, fe, U = view_points(calib, k)
        P = np.vstack([C, E])
        fr = np.r_[fc, fe]
        ab = P[:, 2] > 1.0
        P, fr = P[ab], fr[ab]
        m = P[:, 2] > np.percentile(P[:, 2], 99) - 1.5
        st = scan_step(calib, k)
        F = rim_features(P[m], fr[m], st[0])
        rows, rhs, lines = [], [], []
        for ln in F.lines:
            dd = np.asarray(ln["direction_xy"])
            nrm = np.array([-dd[1], dd[0]]) * np.sign(ln["outward_n"])
            t = np.arange(-0.45, 0.451, 0.05) * ln["length_mm"]
            Q = np.asarray(ln["point_xy_mm"])[None, :] + t[:, None] * dd[None, :]
            Qp = np.column_stack([Q, np.full(len(Q), H)]) @ Ti[:3, :3].T + Ti[:3, 3]
            npart = Ti[:2, :2] @ nrm
            s, _ = boundary(hfun, H, Qp[:, :2], np.tile(npart, (len(Q), 1)), reach=2.0)
            off = -float(np.nanmedian(s))
            if not np.isfinite(off):
                continue
            rows.append(nrm)
            rhs.append(off)
            lines.append({"n_out": nrm.round(3).tolist(), "len": round(ln["length_mm"], 1), "n": ln["n"],
                          "offset_mm": round(off, 4), "pocket": bool(ln.get("pocket"))})
        circ = []
        if circle is not None:
            cc, cr = circle
            ct = (Tpp @ np.r_[cc, H, 1.0])[:2]
            for c in F.circles:
                o = np.asarray(c["centre_xy_mm"]) - ct
                if np.linalg.norm(o) < 2.0:
                    circ.append({"centre_offset_mm": o.round(4).tolist(), "radius_offset_mm": round(c["radius_mm"] - cr, 4)})
                    rows += [np.array([1.0, 0]), np.array([0, 1.0])]
                    rhs += list(o)
        b = np.linalg.lstsq(np.asarray(rows), np.asarray(rhs), rcond=None)[0] if len(rows) >= 2 else None
        out[k] = {"lines": lines, "circles": circ, "b_xy_mm": None if b is None else b.round(4).tolist()}
        print("features", k, json.dumps(out[k]), flush=True)
    return out


if __name__ == "__main__":
    if sys.argv[1] == "--features":
        d = Path(sys.argv[2])
        r = feature_offsets(d, [int(v) for v in sys.argv[3:]] or None)
    elif sys.argv[1] == "--render-clean":
        render_clean(Path(sys.argv[2]))
    else:
        main()
