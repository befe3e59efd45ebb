"""Report stage: overlays, plots and (later) HTML reports of measurement results."""
