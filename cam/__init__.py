"""dexelmill.cam: design geometry (Bezier patches, die profiles) and tool-path planning."""
