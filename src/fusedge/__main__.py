"""``python -m fusedge ...``: the ``fusedge`` command (for ``python -X importtime -m fusedge ...``)."""

from fusedge.cli.app import main

if __name__ == "__main__":
    main()
