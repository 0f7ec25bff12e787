"""The human in the loop: labellers that turn rollout traces into safe/unsafe labels.

All labellers share one on-disk layout per iteration (see :mod:`cospec.labeling.store`), so a
label given is never asked for twice or lost, whichever labeller (or ``cospec label serve``)
took it.
"""

from cospec.labeling.factory import LABELERS, make_labeler
from cospec.labeling.folder import FolderLabeler
from cospec.labeling.oracle import OracleLabeler
from cospec.labeling.plots import save_trace_plot, trace_png, write_animation
from cospec.labeling.protocol import LabelContext, Labeler, LabelingAborted, default_labeller
from cospec.labeling.store import LabelBatch, LabelLog, reduce_labels
from cospec.labeling.teachers import NoisyOracleLabeler
from cospec.labeling.terminal import TerminalLabeler

__all__ = [
    "Labeler",
    "LabelContext",
    "LabelingAborted",
    "OracleLabeler",
    "NoisyOracleLabeler",
    "TerminalLabeler",
    "FolderLabeler",
    "WebLabeler",
    "make_labeler",
    "LABELERS",
    "LabelBatch",
    "LabelLog",
    "reduce_labels",
    "default_labeller",
    "save_trace_plot",
    "trace_png",
    "write_animation",
]


def __getattr__(name: str):
    # the web labeller pulls in FastAPI and uvicorn; import it only when asked for
    if name == "WebLabeler":
        from cospec.labeling.web import WebLabeler

        return WebLabeler
    raise AttributeError(f"module 'cospec.labeling' has no attribute {name!r}")
