"""A small reactive VLA with the interfaces of pi0.5 / X-VLA: encoder, fusion, flow head."""

from taskanchor.backbone.config import BackboneConfig
from taskanchor.backbone.interface import Backbone, BackboneSpec
from taskanchor.backbone.model import SmallVLA

__all__ = ["Backbone", "BackboneConfig", "BackboneSpec", "SmallVLA"]
