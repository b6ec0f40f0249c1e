"""Errors of the pod stage, all under one root so callers can catch them together."""

from edge.errors import SiposeError


class PodError(SiposeError):
    """Anything that went wrong talking to a pod."""


class ProtocolError(PodError):
    """Bytes that are not a valid report; `reason` is a short stable key used for counting."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


class PodDisconnected(PodError):
    """The pod's device node or link went away (unplugged, killed simulator)."""


class PodTimeout(PodError):
    """The pod did not answer within the timeout."""


class CommandFailed(PodError):
    """The pod answered a command with a non-OK status."""
