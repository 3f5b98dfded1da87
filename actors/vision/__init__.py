"""The vision actor: the paper's four parts, coordinate sync, pickup, drop-off and current state.

- actor.py: subscriptions, and what runs on each drone event and on a timer
- pad.py: decoding frames, the pad's homography from its corner tags, rectified views
- sync.py, tags.py: the pad's pose in the world, from AprilTags (SE(3)) or hardcoded
- detector.py: the block detector, YOLO through ONNX or a classical fallback
- dataset.py, train.py: `llmdrone vision dataset` and `llmdrone vision train`
"""

from llmdrone.actors.vision.actor import add_arguments, run

__all__ = ["add_arguments", "run"]
