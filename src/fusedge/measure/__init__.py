"""Measurement stage: robust geometric fits and the 2018 critical-dimension pipeline.

The package is callable: ``fusedge.measure(image, cloud, camera)`` is :func:`fusedge.api.measure`.
"""

from fusedge._lazy import callable_module

callable_module(__name__, "fusedge.api:measure")
