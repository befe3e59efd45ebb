"""fuse stage.

The package is callable: ``fusedge.fuse(range_mm, intensity)`` is :func:`fusedge.api.fuse`.
"""

from fusedge._lazy import callable_module

callable_module(__name__, "fusedge.api:fuse")
