"""The labelling web page: app, server and the web labeller."""

from cospec.labeling.web.app import create_app
from cospec.labeling.web.labeler import WebLabeler
from cospec.labeling.web.server import DEFAULT_PORT, LabelServer, is_loopback

__all__ = ["create_app", "LabelServer", "WebLabeler", "DEFAULT_PORT", "is_loopback"]
