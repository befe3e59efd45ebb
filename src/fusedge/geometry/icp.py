"""The result of an ICP (iterative closest point) registration, in 2-D (pixels) or 3-D (mm).

One type for both ICPs of the project: the fine fusion of two 2-D edge maps
(:func:`fusedge.fuse.icp2d.icp_2d`, pixels, 3 x 3 homogeneous transforms) and the fine registration
of laser-scan views (:func:`fusedge.reconstruct.laser.registration.icp`, mm, 4 x 4). The dimension
is that of ``T_dst_src``; the residual's unit is ``unit`` and the named properties ``rms_px`` /
``rms_mm`` refuse the other unit, so a pixel residual is never read as millimetres.

Imports nothing but NumPy (the ground floor: every stage may use it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ICPResult", "ICP_METHODS_3D", "REFINE_METHODS_3D", "REFINE_METHODS_LASER"]

#: The 3-D ICP variants of the laser-view registration, and the refinements a user may choose.
ICP_METHODS_3D = ("point_to_point", "point_to_plane")
REFINE_METHODS_3D = ("none",) + ICP_METHODS_3D
#: The laser registration's final refinements (``registration.REFINE_METHODS``): those and "auto"
#: (point-to-plane where the views' sloped faces fix the in-plane pose), here so that the laser
#: job checks an option against them before SciPy (which the registration imports) loads.
REFINE_METHODS_LASER = REFINE_METHODS_3D + ("auto",)


@dataclass(frozen=True)
class ICPResult:
    """The outcome of an ICP run.

    Attributes
    ----------
    T_dst_src : ndarray (d+1, d+1)
        Homogeneous transform mapping source points onto the destination (the initial guess
        included): 3 x 3 for 2-D points (px), 4 x 4 for 3-D points (mm).
    rms : float
        RMS residual of the pairs kept in the last iteration, in ``unit`` (NaN: not run).
    unit : str
        ``"px"`` or ``"mm"``.
    iterations : int
    converged : bool
    n_matched : int
        Pairs used in the last iteration.
    inlier_fraction : float
        Fraction of the source points kept as pairs at the end (in [0, 1]; NaN: not run).
    matched : ndarray (N,) bool, optional
        Which source points were paired at the end (the 2-D ICP gives it).
    """

    T_dst_src: np.ndarray
    rms: float
    unit: str
    iterations: int
    converged: bool
    n_matched: int
    inlier_fraction: float
    matched: np.ndarray | None = None

    def __post_init__(self):
        T = np.asarray(self.T_dst_src, dtype=np.float64)
        if T.ndim != 2 or T.shape[0] != T.shape[1] or T.shape[0] not in (3, 4):
            raise ValueError(f"T_dst_src must be 3x3 (2-D) or 4x4 (3-D), got shape {T.shape}")
        if self.unit not in ("px", "mm"):
            raise ValueError(f"unit must be 'px' or 'mm', got {self.unit!r}")
        object.__setattr__(self, "T_dst_src", T)

    @property
    def dim(self) -> int:
        """2 or 3: the dimension of the points."""
        return self.T_dst_src.shape[0] - 1

    def _rms_in(self, unit: str) -> float:
        if self.unit != unit:
            raise AttributeError(f"this ICP's residual is in {self.unit}, not {unit}")
        return self.rms

    @property
    def rms_px(self) -> float:
        """The RMS residual (px) of a 2-D ICP."""
        return self._rms_in("px")

    @property
    def rms_mm(self) -> float:
        """The RMS residual (mm) of a 3-D ICP."""
        return self._rms_in("mm")

    @classmethod
    def not_run(cls, T_dst_src, unit: str, n_source: int = 0) -> "ICPResult":
        """The result standing for an ICP that was not run (the transform kept as it is)."""
        return cls(T_dst_src, float("nan"), unit, 0, False, 0, float("nan"), np.zeros(n_source, bool))
