"""Sample recipe and measure result shared by the report tests."""

RESULT = {  # a measure result in the shape of result.json (two holes, one boundary line)
    "holes": [{"diameter_mm": 2.5031, "sigma_diameter_mm": 0.0004, "quality": {"verdict": "ok"}},
              {"diameter_mm": 4.0, "sigma_diameter_mm": 0.0005, "quality": {"verdict": "doubtful"}}],
    "lines": [{"fit_rms_mm": 0.001}],
    "critical_dimensions": [{"hole": 0, "line": 0, "distance_mm": 12.585, "sigma_mm": 0.0007},
                            {"hole": 1, "line": 0, "distance_mm": 20.0, "sigma_mm": 0.0007}],
}

RECIPE = """
part_number = "PLATE-A"
part_name = "drilled plate"
[[holes]]
id = "H1-D"
name = "hole 1 diameter"
diameter_mm = 2.5
lower_tol_mm = -0.001
upper_tol_mm = 0.004
reference_mm = 2.5030
[[holes]]
name = "H2"
diameter_mm = 4.0
tolerance_mm = 0.01
[[critical_dimensions]]
id = "CD1"
hole = "hole 1 diameter"
distance_mm = 12.6
lower_tol_mm = -0.01
upper_tol_mm = 0.02
"""
