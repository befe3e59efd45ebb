"""fusedge.cli.app._keep_freed_memory: the CLI's allocator setting (glibc's mallopt), never in the user's way."""

import ctypes
import sys

import pytest

from fusedge.cli import app


def test_mallopt_is_called_with_the_thresholds_on_glibc(monkeypatch):
    calls = []

    class Libc:
        @staticmethod
        def mallopt(param, value):
            calls.append((param, value))
            return 1

    for k in [k for k in __import__("os").environ if k.startswith("MALLOC_") or k == "GLIBC_TUNABLES"]:
        monkeypatch.delenv(k)
    monkeypatch.setattr(ctypes, "CDLL", lambda name: Libc())
    Libc.mallopt.argtypes = Libc.mallopt.restype = None
    app._keep_freed_memory()
    assert calls == [(-3, 32 << 20), (-1, 256 << 20), (-2, 64 << 20)]


def test_user_allocator_settings_are_left_alone(monkeypatch):
    monkeypatch.setenv("MALLOC_ARENA_MAX", "2")
    monkeypatch.setattr(ctypes, "CDLL", lambda name: pytest.fail("mallopt called despite MALLOC_* in the environment"))
    app._keep_freed_memory()


def test_no_mallopt_is_no_error(monkeypatch):
    for k in [k for k in __import__("os").environ if k.startswith("MALLOC_") or k == "GLIBC_TUNABLES"]:
        monkeypatch.delenv(k)
    monkeypatch.setattr(ctypes, "CDLL", lambda name: object())  # a C library without mallopt (macOS, musl...)
    app._keep_freed_memory()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_real_mallopt_accepts_the_values():
    libc = ctypes.CDLL(None)
    if not hasattr(libc, "mallopt"):
        pytest.skip("no mallopt")
    assert libc.mallopt(-3, 32 << 20) == 1 and libc.mallopt(-1, 256 << 20) == 1 and libc.mallopt(-2, 64 << 20) == 1
