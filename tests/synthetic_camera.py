"""A known camera for the camera tests: boards rendered through a pinhole camera with distortion,
and an MJPEG stream over HTTP, as an IP camera serves it, that can be stopped and started again."""

from __future__ import annotations

import http.server
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from llmdrone.actors.camera.board import Board

SIZE = (640, 480)
K = np.array([[520.0, 0.0, 324.5], [0.0, 515.0, 236.0], [0.0, 0.0, 1.0]])
DISTORTION = np.array([-0.28, 0.09, 0.0, 0.0, 0.0])
"""Barrel distortion, as a wide webcam lens has."""
SUPERSAMPLE = 2
BACKGROUND = 110

# Poses of the board (degrees about x, y, z; mm): near and far, tilted, in every part of the image.
POSES: tuple[tuple[float, float, float, float, float, float], ...] = (
    (0, 0, 0, 0, 0, 420),
    (30, 0, 5, -50, -30, 440),
    (-30, 0, -5, 50, 30, 440),
    (0, 32, 0, 60, -40, 430),
    (0, -32, 10, -60, 40, 430),
    (20, 20, -8, -95, -60, 470),
    (-20, -20, 8, 95, 60, 470),
    (15, -25, 3, 95, -60, 480),
    (-15, 25, -3, -95, 60, 480),
    (0, 0, 20, 0, 0, 360),
    (25, 15, 0, 0, -75, 450),
    (-25, -15, 0, 0, 75, 450),
)


@dataclass(frozen=True)
class Camera:
    matrix: np.ndarray
    distortion: np.ndarray
    size: tuple[int, int]

    def rays(self) -> np.ndarray:
        """The undistorted normalised image point of each pixel of the supersampled image (H, W, 2)."""
        s = SUPERSAMPLE
        width, height = self.size[0] * s, self.size[1] * s
        fine = self.matrix.copy()
        fine[:2] *= s
        fine[:2, 2] += (s - 1) / 2  # pixel centres: u_fine = s * u + (s - 1) / 2
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        points = cv2.undistortPoints(pixels, fine, self.distortion, criteria=criteria)
        return points.reshape(height, width, 2)


def render(
    board: Board, camera: Camera, poses: Sequence[tuple[float, ...]] = POSES, seed: int = 1
) -> list[np.ndarray]:
    """BGR images of the board at each pose, through the camera, with a little sensor noise."""
    px_per_mm, margin_mm = 4.0, 12.0
    texture = board.image(px_per_mm, margin_mm).astype(np.float32)
    height_mm, width_mm = texture.shape[0] / px_per_mm, texture.shape[1] / px_per_mm
    rays = camera.rays()
    x, y = rays[..., 0].ravel(), rays[..., 1].ravel()
    rng = np.random.default_rng(seed)
    images = []
    for rx, ry, rz, tx, ty, tz in poses:
        rotation = _rotation(rx, ry, rz)
        plane_to_ray = np.column_stack([rotation[:, 0], rotation[:, 1], [tx, ty, tz]])
        ray_to_plane = np.linalg.inv(plane_to_ray)
        homogeneous = ray_to_plane @ np.vstack([x, y, np.ones_like(x)])
        w = homogeneous[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            bx = np.where(w > 0, homogeneous[0] / w, -1e6)
            by = np.where(w > 0, homogeneous[1] / w, -1e6)
        map_x = ((bx + width_mm / 2) * px_per_mm - 0.5).astype(np.float32).reshape(rays.shape[:2])
        map_y = ((by + height_mm / 2) * px_per_mm - 0.5).astype(np.float32).reshape(rays.shape[:2])
        fine = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderValue=BACKGROUND)
        image = cv2.resize(fine, camera.size, interpolation=cv2.INTER_AREA)
        image = np.clip(image + rng.normal(0, 1.5, image.shape), 0, 255).astype(np.uint8)
        images.append(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    return images


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    a, b, c = np.radians([rx, ry, rz])
    x = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    y = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    z = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return x @ y @ z


def write_video(path: str, images: Sequence[np.ndarray], fps: float = 10, repeat: int = 1) -> None:
    height, width = images[0].shape[:2]
    writer = cv2.VideoWriter(path, cv2.VideoWriter.fourcc(*"MJPG"), fps, (width, height))
    assert writer.isOpened()
    for image in images:
        for _ in range(repeat):
            writer.write(image)
    writer.release()


class MjpegServer:
    """Serves images as multipart/x-mixed-replace JPEG over HTTP on a fixed loopback port, round and
    round at fps; stop() drops every client and refuses new ones, start() serves again."""

    def __init__(self, images: Sequence[np.ndarray], fps: float = 20) -> None:
        self.jpegs = [cv2.imencode(".jpg", image)[1].tobytes() for image in images]
        self.period = 1 / fps
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}/stream.mjpg"
        self._server: http.server.ThreadingHTTPServer | None = None
        self._stopped = threading.Event()

    def start(self) -> MjpegServer:
        owner = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                i = 0
                try:
                    while not owner._stopped.is_set():
                        jpeg = owner.jpegs[i % len(owner.jpegs)]
                        head = f"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                        self.wfile.write(head.encode() + jpeg + b"\r\n")
                        i += 1
                        time.sleep(owner.period)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args: object) -> None:
                pass

        self._stopped.clear()
        http.server.ThreadingHTTPServer.allow_reuse_address = True
        server = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        server.daemon_threads = True
        threading.Thread(target=server.serve_forever, daemon=True).start()
        self._server = server
        return self

    def stop(self) -> None:
        self._stopped.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
