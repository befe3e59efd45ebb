"""Make docs/img/side_face_strip.png and side_face_hidden_top.png: crops of `fusedge measure`'s edge
choice at a side-face strip.

Simulated plain plates (800 x 600 px, a table behind them) whose side face the camera sees beyond the
boundary: seed 300, a 5.4 px strip with both edges in the image; seed 100, a 7.4 px strip of a face as
bright as the top, whose far edge is the only edge the image shows. Each crop (enlarged 8x) shows the
accepted edge points (green), the reported top edge (blue) and the other long parallel edges the 2-D
stage saw (grey).

    .venv/bin/python docs/img/make_measure_figures.py
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from fusedge.geometry.plane import PlaneFrame
from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate
from fusedge.types import Plane

HERE = Path(__file__).resolve().parent
ZOOM = 8
HALF = 28  # crop half-size, px


def crop(seed: int, out: Path) -> None:
    s = simulate_plate(seed, texture="plain", image_size=(800, 600), side_face="visible")
    cam = camera_from_dict(s.calib)
    m = measure_part(s.image, s.cloud_mm, cam)
    ln = m.lines[0]
    frame = PlaneFrame(Plane(np.asarray(m.plane["normal"], float), float(m.plane["d_mm"])))
    d_ab = np.array([ln.direction @ frame.u, ln.direction @ frame.v])
    centre = cam.project(ln.point_mm[None])[0]
    x0, y0 = int(round(centre[0])) - HALF, int(round(centre[1])) - HALF
    crop = s.image[y0:y0 + 2 * HALF, x0:x0 + 2 * HALF]
    big = cv2.cvtColor(cv2.resize(crop, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)

    def to_big(uv):  # pixel centres at integers: pixel (x0, y0) spans big[0:ZOOM, 0:ZOOM]
        return (np.asarray(uv, float) - [x0, y0] + 0.5) * ZOOM

    def draw_line(point_mm, colour, thick):
        p_ab = frame.to_2d(np.asarray(point_mm, float)[None])[0]
        t = np.linspace(-3, 3, 601)
        uv = to_big(cam.project(frame.to_3d(p_ab + t[:, None] * d_ab)))
        cv2.polylines(big, [np.round(uv * 16).astype(np.int32)], False, colour, thick, cv2.LINE_AA, shift=4)

    choice = ln.quality["edge_choice"]
    toward = np.asarray(choice["toward_part"], float)
    for c in choice["competing_edges"]:
        if c["long"]:
            draw_line(ln.point_mm + c["offset_mm"] * toward, (170, 170, 170), 2)
    for u, v in to_big(ln.edge_uv_px):
        if 0 <= u < big.shape[1] and 0 <= v < big.shape[0]:
            cv2.circle(big, (int(round(u)), int(round(v))), 2, (0, 220, 0), -1, cv2.LINE_AA)
    draw_line(ln.point_mm, (255, 120, 0), 1)
    strip = choice["side_face_strip_px"]
    far = [c for c in choice["competing_edges"] if c["long"]]
    pred = choice.get("top_edge_predicted")
    if pred:
        how = "one predicted strip inside the far edge"
    elif (choice.get("top_side_3d") or {}).get("decisive"):
        how = "where the cloud's top surface ends"
    else:
        how = "inner edge of the predicted pair" if choice["paired"] else "innermost"
    legend = [("top edge (reported): " + how, (255, 120, 0)),
              (f"far edge of the side face, {abs(far[0]['offset_px']):.1f} px beyond" if far else
               ("the face's far edge (green points): the only edge in the image" if pred else ""), (170, 170, 170)),
              (f"predicted strip {strip:.1f} px (plate thickness from the table plane)", (255, 255, 255)),
              ("green: accepted sub-pixel edge points; image enlarged 8x", (0, 220, 0))]
    pad = np.zeros((22 * len(legend) + 10, big.shape[1], 3), np.uint8)
    for i, (text, colour) in enumerate(legend):
        cv2.putText(pad, text, (8, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(out), np.vstack([big, pad]))
    print(f"wrote {out} (strip {strip:.1f} px, verdict {ln.verdict})")


def main() -> None:
    crop(300, HERE / "side_face_strip.png")
    crop(100, HERE / "side_face_hidden_top.png")


if __name__ == "__main__":
    main()
