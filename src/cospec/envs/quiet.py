"""Importing Gymnasium and Safety-Gymnasium without the notice a third party prints meanwhile.

``import gymnasium`` loads gymnasium-robotics as a plugin, and that package prints a notice about
its Adroit environments' rewards to standard error (nothing cospec uses; a ``print``, so warning
filters do not reach it). :func:`import_quietly` drops exactly that notice during the import and
passes every other line on.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from collections.abc import Iterator
from types import ModuleType

__all__ = ["import_quietly", "ADROIT_NOTICE"]

#: A fragment of the gymnasium-robotics notice (farama_notifications' Adroit message).
ADROIT_NOTICE = "environment's reward functions were updated in v1.2.1"


@contextlib.contextmanager
def _without_adroit_notice() -> Iterator[None]:
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf):
            yield
    finally:
        rest = [line for line in buf.getvalue().splitlines(True) if ADROIT_NOTICE not in line]
        if rest:
            sys.stderr.write("".join(rest))


def import_quietly(name: str) -> ModuleType:
    """``importlib.import_module(name)``, without gymnasium-robotics' Adroit notice."""
    module = sys.modules.get(name)
    if module is not None:
        return module
    with _without_adroit_notice():
        return importlib.import_module(name)
