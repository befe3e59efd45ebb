"""sim stage: simulated scenes with exact ground truth (shares no code with what it tests).

``fusedge.sim.plate(seed, ...)`` simulates a drilled plate (:func:`fusedge.sim.plate.simulate_plate`:
the module is callable) and ``fusedge.sim.write_plate(scene, folder)`` writes it as a capture
folder (image.png, cloud.ply, calib.json, truth.json).
"""

from fusedge._lazy import callable_module
from fusedge.sim import plate as _plate  # noqa: F401  (made callable below)
from fusedge.sim.plate import write_plate_scene as write_plate

callable_module("fusedge.sim.plate", "fusedge.sim.plate:simulate_plate")

__all__ = ["plate", "write_plate"]
