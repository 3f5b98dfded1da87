"""The vision actor: the paper's four parts, coordinate sync, pickup, drop-off and current state.

- actor.py: subscriptions, and what runs on each drone event and on a timer
- pad.py: decoding frames, the pad's homography from its corner tags, rectified views
- sync.py, tags.py: the pad's pose in the world, from AprilTags (SE(3)) or hardcoded
- workarea.py: the part of a frame where blocks can be, which the detector looks at
- detector.py: the block detector, YOLO through ONNX or a classical fallback
- tracker.py: an IoU tracker that keeps each detected block's id from frame to frame
- pickup.py: did the block leave its supply slot (tracked blocks and Lucas-Kanade features)
- state.py: which cell and level a dropped block landed in, from one view or several
- verify.py: does the whole pad look as it would with the blocks the build believes in
- models/: the shipped detector (blocks.onnx) and how it was made

The detector's dataset and training are offline tools, in training/.
"""

from llmdrone.actors.vision.actor import add_arguments, run

__all__ = ["add_arguments", "run"]
