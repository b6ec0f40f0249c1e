"""Real motion capture: BVH parsing, joint-name tables, manifests, retargeting onto the 24-joint body.

`load_motion(path)` is the entry point; see edge.mocap.retarget.
"""

from edge.mocap.retarget import Motion, load_motion

__all__ = ["Motion", "load_motion"]
