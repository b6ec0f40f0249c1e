"""Live output of poses to other programs: our own UDP datagram format, and VMC (OSC over UDP).

`pose.PoseFrame` is what every sink sends; `udp` holds the sipose wire format (FORMAT.md beside this file)
and its sender, `osc` a minimal OSC 1.0 codec, `vmc` the VMC protocol's performer side. Sinks never block
the pipeline and never raise on a send: no listener is normal for UDP, so failures are counted instead.
"""

from edge.errors import SiposeError


class OutputError(SiposeError):
    """A pose, an address or a datagram is malformed (a failed send is counted, never raised)."""


__all__ = ["OutputError"]
