"""Laser-stripe 3-D reconstruction (the 2009 paper's section II): stripes, triangulation,
registration, integration. Entry point: :func:`fusedge.reconstruct.laser.pipeline.reconstruct_laser`."""
