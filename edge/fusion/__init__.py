"""Fusion: the network's input/output encoding (encoding.py) and its onnxruntime inference step."""

from edge.errors import SiposeError


class FusionError(SiposeError):
    """Fusion inputs or outputs have the wrong shape, or a model does not match this code's encoding."""


__all__ = ["FusionError"]
