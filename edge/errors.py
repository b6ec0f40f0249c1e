"""The one root exception of the edge runtime; every module raises a subclass of it."""


class SiposeError(Exception):
    """Root of every error the sipose runtime raises on purpose."""
