"""Lazy exports for package __init__ files: `import tenslab` stays cheap (`tenslab --help`
starts without numpy or numba), and a name's module is imported on first use (PEP 562)."""

from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, exports: dict[str, str]):
    """(__getattr__, __dir__) for a package whose public `exports` map a name to the module
    that defines it, relative to the package (".solver"), or to "module:attribute" when the
    public name differs from the module's."""

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attribute = exports[name].partition(":")
        value = getattr(importlib.import_module(module, package), attribute or name)
        vars(sys.modules[package])[name] = value  # the next access is a plain attribute
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
