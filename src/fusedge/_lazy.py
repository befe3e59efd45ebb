"""Ground-floor helper: a module that can be called like its main function.

``fusedge.measure`` is the measure stage's package *and* the API function ``fusedge.measure(...)``;
``fusedge.fuse`` likewise, and ``fusedge.sim.plate`` is the plate simulator's module and
``fusedge.sim.plate(seed)``. A Python package attribute is replaced by the subpackage as soon as
that is imported, so the function cannot simply sit beside it: the module itself becomes callable
(its class is swapped for a ModuleType subclass with ``__call__``), and the call resolves its
target only when made. Nothing is imported here.
"""

from __future__ import annotations

import importlib
import sys
import types

__all__ = ["callable_module"]


def _resolve(target: str):
    mod, _, attr = target.partition(":")
    return getattr(importlib.import_module(mod), attr)


def callable_module(name: str, target: str) -> None:
    """Make the (imported) module ``name`` callable: ``module(*a, **k)`` calls ``target`` ("pkg.mod:attr")."""
    module = sys.modules[name]

    class CallableModule(types.ModuleType):
        def __call__(self, *args, **kwargs):
            return _resolve(target)(*args, **kwargs)

    CallableModule.__call__.__doc__ = f"Calls :func:`{target.replace(':', '.')}`."
    module.__class__ = CallableModule
