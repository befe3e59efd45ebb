"""File-level jobs: read -> stage -> report, one per command.

The CLI, the batch layer, the tests and the benchmarks call these same functions. A job reads its
inputs with :mod:`fusedge.io`, runs one stage (arrays or typed objects in, a frozen result out),
and hands the result to :mod:`fusedge.report`, which builds the result dict and writes the files.
Each job returns the result dict it wrote (``result.json``'s content).
"""
