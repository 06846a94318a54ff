"""Table 5-2 / appendix C of the seed thesis (SURFCAM results for its three dies), typed in.

Values as printed (table 5-2; appendix C gives the same rows except the u/w tolerance of the
cubic and compound dies, printed there as 0.064 & 0.02 and 0.0833 & 0.02 mm).  Path lengths
are printed in "m" (330 m etc.): with the printed feed of 1671.1 mm/min and 197 min total time
these are most plausibly metres of total (roughing + finishing) travel; kept as printed.
"""
THESIS_TABLE_5_2 = {
    "cubic_bezier": {
        "title": "Bezier profile die (approximated length segment)",
        "tolerance_u_w_mm": [0.064, 0.2], "scallop_mm": 0.06, "min_radius_of_curvature_mm": 1.948,
        "cutter_radius_roughing_mm": 8, "cutter_radius_finishing_mm": 2.5,
        "side_step_mm": 0.8, "forward_step_mm": "variable", "cc_points": 1080, "segments": 1295,
        "passes": 108, "path_length_printed": "330 m", "file_bytes": 1229914,
        "gcode_blocks": 5515, "total_time_min": 197.471, "finishing_time_min": 59.301},
    "interpolator_bezier": {
        "title": "Interpolator Bezier profile die (better length segment)",
        "tolerance_u_w_mm": [0.01, 0.01], "scallop_mm": 0.04, "min_radius_of_curvature_mm": 1.948,
        "cutter_radius_roughing_mm": 8, "cutter_radius_finishing_mm": 2.5,
        "side_step_mm": 0.7, "forward_step_mm": 0.3, "cc_points": 4216, "segments": 3843,
        "passes": 124, "path_length_printed": "377.8 m", "file_bytes": 148738,
        "gcode_blocks": 6569, "total_time_min": 226.074, "finishing_time_min": 74.440},
    "compound_crhs": {
        "title": "Compound-CRHS profile die",
        "tolerance_u_w_mm": [0.0833, 0.2], "scallop_mm": 0.06, "min_radius_of_curvature_mm": 1.949,
        "cutter_radius_roughing_mm": 8, "cutter_radius_finishing_mm": 2.5,
        "side_step_mm": 0.8, "forward_step_mm": 1.0, "cc_points": 1404, "segments": 1619,
        "passes": 108, "path_length_printed": "333.8 m", "file_bytes": 131406,
        "gcode_blocks": 4442, "total_time_min": 199.745, "finishing_time_min": 65.8836},
}


def guess_die(name: str):
    """The table-5-2 key for a design name/file (None if it is not one of the three dies)."""
    n = (name or "").lower()
    if "crhs" in n:
        return "compound_crhs"
    if "interp" in n:
        return "interpolator_bezier"
    if "bezier" in n or "cubic" in n or "case" in n:
        return "cubic_bezier"
    return None
