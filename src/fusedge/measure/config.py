"""Measurement settings (all unit-suffixed), loadable from a recipe's ``[settings]`` table."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from fusedge.errors import InputError


@dataclass(frozen=True)
class MeasureConfig:
    mode: str = "fused"                 # fused | 2d | 3d
    edges3d: str = "step"               # step (Algorithm 1) | laplacian (eq. (1)-(4))
    lateral_resolution_mm: float | None = None  # down-sampling pitch; None = automatic (max_grid_cells)
    max_grid_cells: int = 100_000       # automatic down-sampling: an integer multiple of the cloud's pitch
    outlier_std_ratio: float = 4.0
    step_radius_cells: int = 3
    laplacian_threshold_mm: float = 0.5
    roi_inner_mm: float = 0.6           # ROI reaches this far into the hole / off the part from the 3-D edge
    roi_outer_mm: float = 0.3           # and this far onto the part
    smoothing_sigma_px: float = 1.0     # Gaussian pre-smoothing of the 2-D gradient
    max_normal_angle_deg: float = 30.0  # edge normal vs expected feature normal
    min_hole_diameter_mm: float = 0.8
    max_hole_diameter_mm: float = 20.0
    min_line_length_mm: float = 3.0
    max_holes_2d: int = 6               # --mode 2d: Hough candidates kept
    # Self-assessment: a feature is "doubtful" when any of these fails (see docs/measure.md).
    min_ok_coverage_deg: float = 300.0  # hole rim seen over at least this angle
    min_ok_line_coverage: float = 0.6   # boundary edge points over at least this fraction of its length
    max_rms_over_expected: float = 8.0  # fit rms / expected edge noise (D.1) ...
    rms_floor_px: float = 0.5           # ... unless the rms is below this anyway (fibre texture: up to ~0.3 px)
    min_competing_edge_gap_px: float = 3.0  # another long edge closer than this biases the chosen one
    max_saturated_fraction: float = 0.2  # edge points whose bright side is saturated
    # A weak edge (its expected noise, D.1 from the ROI's noise and the edge's contrast, above
    # max_expected_edge_noise_px) is doubtful when its expanded uncertainty (U = k u, k = 2: its own budget,
    # which carries the edge noise, and the texture that pulls a weak edge through the fit's rms) exceeds
    # max_ok_expanded_u_mm: it cannot be ok to the accuracy `measure` is held to (the benchmarks' 10 um).
    # A boundary against a table as bright as the top, 10-12 um off (independent renderer scene 15), states
    # U = 30 um: doubtful; the same set-up on our simulator, right to 0.3 um, states U ~ 1 um: ok (the
    # bound alone, before, called it doubtful). expanded_u_rule "all": every feature whose U exceeds
    # max_ok_expanded_u_mm is doubtful (variety benchmark: 102 of 160 features doubtful against 75).
    max_expected_edge_noise_px: float = 0.3
    max_ok_expanded_u_mm: float = 0.010
    expanded_u_rule: str = "weak_edges"  # weak_edges | all
    # A hole rim blurred over this many px or more (the edge profile's blur) whose fit scatters more than
    # max_blurred_rms_px: the sub-pixel edge of a wide, noisy step drifts toward its noisier side (see
    # docs/measure.md; variety benchmark seeds 711-713, 724, 741: 0.1-0.2 px at 0.4-0.6 px scatter).
    blur_doubt_px: float = 2.0
    max_blurred_rms_px: float = 0.4
    # A back-lit hole (rim_parallax): doubtful when its bright aperture may be bounded by the bottom rim
    # lying this far inside on average (px), or when its dark wall strip, uncorrected, can move the rim by
    # this much over the turn (px).
    parallax_doubt_px: float = 0.3
    pull_doubt_px: float = 0.15
    # The cloud's per-point quality (PLY sigma_mm / residual_mm, see fusedge.measure.point_quality):
    point_quality: str = "auto"         # auto (reject points beyond the bound when the cloud has one) | off
    point_sigma_ratio: float = 3.0      # reject sigma_mm > this x its median
    point_residual_sigmas: float = 4.0  # reject |residual_mm - median| > this x its robust sigma

    def __post_init__(self):
        from fusedge.validate import check_settings  # types, ranges, units (validate.MEASURE_SETTINGS)

        check_settings({f.name: getattr(self, f.name) for f in fields(self)}, known=(f.name for f in fields(self)))

    def with_updates(self, **kw) -> "MeasureConfig":
        names = {f.name for f in fields(self)}
        bad = [k for k in kw if k not in names]
        if bad:
            raise InputError(f"unknown setting(s): {', '.join(bad)} (known: {', '.join(sorted(names))})")
        return replace(self, **kw)
