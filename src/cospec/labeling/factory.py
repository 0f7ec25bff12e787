"""make_labeler: build a labeller by name, for the loop and the command line."""

from __future__ import annotations

import inspect
from typing import Any

from cospec.errors import ConfigError
from cospec.labeling.folder import FolderLabeler
from cospec.labeling.oracle import OracleLabeler
from cospec.labeling.protocol import Labeler
from cospec.labeling.teachers import NoisyOracleLabeler
from cospec.labeling.terminal import TerminalLabeler

__all__ = ["LABELERS", "make_labeler"]

LABELERS = ("oracle", "terminal", "folder", "web", "noisy")
#: The labellers that answer from the true formula (option formula= is required).
NEEDS_FORMULA = ("oracle", "noisy")


def _class(name: str) -> type:
    if name == "web":  # FastAPI and uvicorn only when the web page is wanted
        from cospec.labeling.web import WebLabeler

        return WebLabeler
    return {
        "oracle": OracleLabeler,
        "noisy": NoisyOracleLabeler,
        "terminal": TerminalLabeler,
        "folder": FolderLabeler,
    }[name]


def make_labeler(name: str, **options: Any) -> Labeler:
    """A labeller by name: "oracle" or "noisy" (both need formula=), "terminal", "folder", "web".

    "noisy" is :class:`~cospec.labeling.teachers.NoisyOracleLabeler`, a simulated teacher that
    makes mistakes (options p, mode, scale, stubborn, seed).

    Options are the labeller's constructor arguments; None values are dropped, so a caller can
    pass its command-line options straight through. ConfigError names a wrong name or option.
    """
    if name not in LABELERS:
        raise ConfigError(f"labeler must be one of {', '.join(LABELERS)}; got {name!r}")
    cls = _class(name)
    options = {k: v for k, v in options.items() if v is not None}
    accepted = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    for key in options:
        if key not in accepted:
            raise ConfigError(
                f"labeler {name!r} has no option {key!r}; it takes {', '.join(accepted) or 'none'}"
            )
    if name in NEEDS_FORMULA and "formula" not in options:
        raise ConfigError(f"labeler {name!r} needs the true formula (option 'formula')")
    try:
        return cls(**options)
    except ValueError as exc:
        raise ConfigError(f"labeler {name!r}: {exc}") from None
