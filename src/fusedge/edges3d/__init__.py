"""edges3d stage."""
