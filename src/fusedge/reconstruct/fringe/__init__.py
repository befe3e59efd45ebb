"""Phase-shift fringe-projection reconstruction (the 2018 paper's probe).

- :mod:`.phase`: N-step phase shifting, gamma compensation, temporal unwrapping, quality mask.
- :mod:`.triangulation`: camera-projector triangulation (projector as an inverse camera) and the
  reference-plane phase-to-height model.
- :mod:`.calib`: FRINGE.json parsing and validation.
- :mod:`.pipeline`: frames folder -> cloud, depth, texture, quality, calibration.
"""
