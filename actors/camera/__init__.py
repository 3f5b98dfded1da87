"""The camera actor and its calibration."""

from llmdrone.actors.camera.actor import add_arguments, run

__all__ = ["add_arguments", "run"]
