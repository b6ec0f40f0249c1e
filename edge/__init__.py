"""sipose edge runtime: pods, camera, fusion, tracker, recording, live output."""

__version__ = "0.1.0"
