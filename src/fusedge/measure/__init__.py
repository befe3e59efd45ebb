"""Measurement stage: robust geometric fits and the 2018 critical-dimension pipeline."""
