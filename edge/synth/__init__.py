"""Sensor synthesis: virtual IMU pods and a virtual stereo camera on real mocap, plus foot-contact labels.

Modules: `imu` (the six pods, model or pod-simulator mode), `contact` (foot contact from foot speed),
`stereo`, `conditions` (the camera side; where the keypoints sit on the body is edge.body.keypoints).
This package file only holds the root error, so that importing one stage does not drag in the others.
"""

from edge.errors import SiposeError


class SynthError(SiposeError):
    """Root of the synthesis errors: bad inputs or settings, or a pod simulator that failed."""
