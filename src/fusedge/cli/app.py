"""Entry point of the ``fusedge`` command.

Exit codes: 0 done, 1 measured but out of tolerance, 2 bad input, 3 nothing measurable found.
User errors print one line ``fusedge: error: <file>: <problem>`` on stderr, never a traceback.
"""

from __future__ import annotations

import sys

from fusedge.cli._apps import app
from fusedge.cli._common import option_words
from fusedge.errors import EstimationError, InputError, NothingFoundError

# Command modules register themselves on the apps when imported.
from fusedge.cli import cmd_fit_transform  # noqa: F401,E402
from fusedge.cli import cmd_reconstruct_fringe  # noqa: F401,E402
from fusedge.cli import cmd_sim_fringe  # noqa: F401,E402
from fusedge.cli import cmd_measure  # noqa: F401,E402
from fusedge.cli import cmd_repeat  # noqa: F401,E402
from fusedge.cli import cmd_demo  # noqa: F401,E402
from fusedge.cli import cmd_sim_block  # noqa: F401,E402
from fusedge.cli import cmd_sim_plate  # noqa: F401,E402
from fusedge.cli import cmd_fuse  # noqa: F401,E402
from fusedge.cli import cmd_reconstruct_laser  # noqa: F401,E402
from fusedge.cli import cmd_sim_laser  # noqa: F401,E402
from fusedge.cli import cmd_calibrate_camera  # noqa: F401,E402
from fusedge.cli import cmd_sim_calibration  # noqa: F401,E402
from fusedge.cli import cmd_calibrate_extrinsics  # noqa: F401,E402
from fusedge.cli import cmd_calibrate_laser  # noqa: F401,E402
from fusedge.cli import cmd_calibrate_fringe  # noqa: F401,E402
from fusedge.cli import cmd_report  # noqa: F401,E402
from fusedge.cli import cmd_batch  # noqa: F401,E402

__all__ = ["app", "main", "run"]


def run(argv: list[str] | None = None) -> int:
    """Run the CLI with ``argv`` (without the program name) and return the exit code."""
    try:
        app(args=argv, prog_name="fusedge")  # standalone: usage errors exit 2 by themselves
    except SystemExit as e:
        code = e.code
        if code is None:
            return 0
        if isinstance(code, int):
            return code
        sys.stderr.write(f"{code}\n")
        return 1
    except InputError as e:
        sys.stderr.write(f"fusedge: error: {option_words(e.problem, e.path)}\n")
        return 2
    except (NothingFoundError, EstimationError) as e:
        # (an estimation that found nothing and was not turned into a NothingFoundError with its
        # file by the command itself: still exit 3, one line, no traceback)
        sys.stderr.write(f"fusedge: nothing measurable: {e}\n")
        return 3
    except (FileNotFoundError, IsADirectoryError, PermissionError) as e:
        name = getattr(e, "filename", None) or ""
        sys.stderr.write(f"fusedge: error: {name}: {e.strerror or e}\n")
        return 2
    return 0


def main() -> None:
    sys.exit(run(sys.argv[1:]))


if __name__ == "__main__":
    main()
