"""Placeholder: being written (the pad's pose in the world)."""

from __future__ import annotations

import argparse

import numpy as np

from llmdrone.schemas.messages import CameraInfo, PadPose
from llmdrone.schemas.pad import PadLayout


class PadSync:
    def __init__(self, layout: PadLayout, args: argparse.Namespace) -> None:
        self.layout = layout

    def update(self, gray: np.ndarray, info: CameraInfo | None, stamp_ns: int, camera: str) -> PadPose | None:
        return None


def add_sync_arguments(parser: argparse.ArgumentParser) -> None:
    pass
