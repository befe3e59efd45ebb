"""Entry point of the ``fusedge`` command.

Exit codes: 0 done, 1 measured but out of tolerance, 2 bad input, 3 nothing measurable found.
User errors print one line ``fusedge: error: <file>: <problem>`` on stderr, never a traceback.
"""

from __future__ import annotations

import sys
import warnings

from fusedge.errors import EstimationError, InputError, NothingFoundError

# (typer, ``fusedge.cli._apps`` and ``_common`` are imported by the functions that use them)

#: The command modules (each registers its commands on the apps when imported), in the order
#: ``fusedge --help`` lists them, by the first word of the command line.
COMMAND_MODULES = {
    "fit-transform": ("cmd_fit_transform",),
    "reconstruct": ("cmd_reconstruct_fringe", "cmd_reconstruct_laser"),
    "sim": ("cmd_sim_fringe", "cmd_sim_block", "cmd_sim_plate", "cmd_sim_laser", "cmd_sim_calibration"),
    "measure": ("cmd_measure",),
    "repeat": ("cmd_repeat",),
    "demo": ("cmd_demo",),
    "fuse": ("cmd_fuse",),
    "calibrate": ("cmd_calibrate_camera", "cmd_calibrate_extrinsics", "cmd_calibrate_laser", "cmd_calibrate_fringe"),
    "report": ("cmd_report",),
    "batch": ("cmd_batch",),
}
_ORDER = [m for mods in COMMAND_MODULES.values() for m in mods]
_registered: set = set()


def register_commands(argv: list[str] | None = None):
    """Register the commands ``argv`` runs (its first word's modules), or all of them (no argv, an
    option such as ``--help`` first, an unknown command); returns the Typer app.

    A command line names its command first, so ``fusedge measure ...`` builds the measure command
    alone (the other command modules and their Typer commands cost ~30 ms of every start)."""
    import importlib

    from fusedge.cli import _apps

    first = argv[0] if argv else None
    mods = COMMAND_MODULES.get(first, _ORDER) if first else _ORDER
    new = [m for m in mods if m not in _registered]
    earlier = bool(_registered)
    for m in new:
        importlib.import_module(f"fusedge.cli.{m}")
        _registered.add(m)
    if new and earlier:
        # registered in two steps (one command, then all, in one process): --help's order
        key = {f"fusedge.cli.{m}": i for i, m in enumerate(_ORDER)}
        _apps.app.registered_commands.sort(key=lambda c: key.get(getattr(c.callback, "__module__", ""), 0))
    return _apps.app


def __getattr__(name):
    if name == "app":  # `from fusedge.cli.app import app`: the whole CLI
        return register_commands()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["app", "main", "run"]  # noqa: F822 (app: the module __getattr__ above builds it on demand)


def run(argv: list[str] | None = None) -> int:
    """Run the CLI with ``argv`` (without the program name) and return the exit code.

    Every failure the user can cause ends in one line on stderr (``docs/troubleshooting-errors.md``):
    a usage error (missing or unknown option, a value of the wrong type) and an :class:`InputError`
    exit 2, nothing measurable 3; a write that failed (full disk, no permission) and an exhausted
    memory exit 2 with the file and the system's reason.
    """
    import typer

    from fusedge.cli._common import command_of, option_words

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        with warnings.catch_warnings():  # numpy's RuntimeWarnings and the like: not the user's business
            warnings.simplefilter("ignore")
            code = register_commands(argv)(args=argv, prog_name="fusedge", standalone_mode=False)
        return code if isinstance(code, int) else 0
    except typer.TyperException as e:  # typer's usage errors (click's UsageError), one line
        return _usage_error(e)
    except InputError as e:
        sys.stderr.write(f"fusedge: error: {option_words(e.problem, e.path, command_of(argv))}\n")
        return 2
    except (NothingFoundError, EstimationError) as e:
        # (an estimation that found nothing and was not turned into a NothingFoundError with its
        # file by the command itself: still exit 3, one line, no traceback)
        sys.stderr.write(f"fusedge: nothing measurable: {e}\n")
        return 3
    except OSError as e:  # a file the system refused: missing, not readable, disk full, ...
        name = getattr(e, "filename", None) or ""
        why = e.strerror or str(e)
        sys.stderr.write(f"fusedge: error: {name + ': ' if name else ''}{why}\n")
        return 2
    except MemoryError:
        sys.stderr.write("fusedge: error: out of memory: the inputs or the options ask for more memory than "
                         "this machine has (see docs/troubleshooting-errors.md)\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("fusedge: interrupted; nothing was written\n")
        return 130


def _usage_error(e) -> int:
    """Typer's usage error on one line, ``fusedge: error: <what> (see fusedge CMD --help)``; the
    help of a group called without a command is shown as it is."""
    ctx = getattr(e, "ctx", None)
    if type(e).__name__ == "NoArgsIsHelpError":  # `fusedge sim`: the group's help
        e.show()
        return int(getattr(e, "exit_code", 2))
    msg = " ".join(e.format_message().split()) if hasattr(e, "format_message") else str(e)
    msg = msg.replace("'", "") if msg.startswith(("Missing option", "Missing argument", "No such option")) else msg
    msg = msg.rstrip(".")
    if msg.startswith("Missing argument "):  # the argument as --help shows it (SCAN_DIR)
        msg = "Missing argument " + msg[len("Missing argument "):].upper()
    hint = f" (see {ctx.command_path} --help)" if ctx is not None else ""
    sys.stderr.write(f"fusedge: error: {msg[:1].lower() + msg[1:]}{hint}\n")
    return int(getattr(e, "exit_code", 2)) or 2


def _keep_freed_memory() -> None:
    """glibc only (via ctypes; elsewhere, or where the user tunes the allocator through MALLOC_* or
    GLIBC_TUNABLES, nothing): freed blocks up to 32 MB stay in the process (M_MMAP_THRESHOLD) and up to
    256 MB of free heap top (M_TRIM_THRESHOLD, M_TOP_PAD 64 MB) are kept instead of returned to the
    system. Each stage allocates and frees MB-size arrays part after part; given back, they come back as
    fresh zeroed pages whose first touch costs more than the arithmetic in them (measured on a boundary's
    2-D fit: 0.83-0.92x the CPU time under load; docs/measure.md). The memory stays the process's until
    it exits."""
    import os

    if os.environ.get("GLIBC_TUNABLES") or any(k.startswith("MALLOC_") for k in os.environ):
        return
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no C library by that name, or no mallopt in it
        return
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    for param, value in ((-3, 32 << 20), (-1, 256 << 20), (-2, 64 << 20)):  # M_MMAP_THRESHOLD, M_TRIM_THRESHOLD, M_TOP_PAD
        mallopt(param, value)


def main() -> None:
    argv = sys.argv[1:]
    if argv[:1] and argv[0] in COMMAND_MODULES and not {"--help", "-h"} & set(argv):
        _keep_freed_memory()  # (a command that computes: not for --help, whose cold start ctypes would slow)
    if argv[:1] == ["measure"]:
        # A measure process is short and frees its memory by reference counting (its arrays, the
        # readers' bytes): the cyclic garbage collector's ~70 young-generation passes over the
        # objects that the imports and the stages allocate (20-90 ms of a run, more under load) find
        # next to nothing, so it stays off for the few reference cycles left until the exit.
        import gc

        gc.disable()
    code = run(argv)
    # The process ends here: the interpreter's finalisation runs its garbage collections over every
    # object still alive (numpy's, OpenCV's, typer's modules, the command's arrays), 30-60 ms of a
    # `fusedge measure`. Frozen, they are skipped; atexit handlers, finalizers registered with
    # weakref.finalize and the flushing of the standard streams still run, and what refcounting
    # frees is freed as before.
    import gc

    gc.freeze()
    if argv[:1] == ["measure"]:
        # A measure command has written and renamed all of its files and runs nothing in the
        # background: the interpreter's finalisation (tearing down every module, numpy's and
        # OpenCV's among them, 15-30 ms under load even with the objects frozen) is skipped, the
        # standard streams flushed first. Other commands (batch's workers, Dask) exit as usual.
        import os

        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):  # (a closed pipe: nothing more can be said)
            pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    main()
