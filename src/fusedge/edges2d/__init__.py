"""edges2d stage."""
