"""fusedge: fuse 3-D data with 2-D intensity images for reconstruction, edge fusion and
critical-dimension measurement in automated optical inspection.

Stages (a stage never imports a later one)::

    errors, types, geometry  ->  io, sim  ->  reconstruct  ->  edges2d / edges3d
        ->  fuse  ->  measure  ->  report  ->  batch  ->  cli
"""

__version__ = "0.1.0"
