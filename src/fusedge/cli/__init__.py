"""Command-line interface: parses arguments, calls one job, prints its result. Computes nothing.

Start-up is kept short (``fusedge --help`` <= 0.3 s): the command modules import only typer at
module level (the jobs and stages inside the command bodies), and the help is plain text: Typer's
Rich formatting costs more to import than the whole rest of the CLI (set ``TYPER_USE_RICH=1`` to
have it).
"""

import os

os.environ.setdefault("TYPER_USE_RICH", "0")
