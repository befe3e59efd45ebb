"""Gauge and process-capability statistics: pure functions on arrays of measured values.

- :func:`type1_gauge_study` — one part measured N times (``fusedge repeat``): Cg, Cgk, bias t-test.
- :func:`process_capability` — many parts (a batch): Cp, Cpk, Pp, Ppk with confidence intervals.
"""

from fusedge.spc.capability import Capability, process_capability, sigma_within
from fusedge.spc.gauge import GaugeStudy, type1_gauge_study

__all__ = ["Capability", "GaugeStudy", "process_capability", "sigma_within", "type1_gauge_study"]
