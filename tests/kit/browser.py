"""A headless browser for the viewer's end-to-end tests, and what they look for in its screenshots.

Debian's chromium (``/usr/bin/chromium``, installed by ``.ci/run``), driven by playwright: never a
downloaded browser; a test skips, saying why, where it is absent. WebGL runs in software
(SwiftShader) there, which is enough for viser's scene. The checks project a point of W through the
camera the page reports to the viser server (OpenCV axes: x right, y down, z forward; ``fov`` the
vertical field of view) and look for pixels of the expected hue around it.
"""

from __future__ import annotations

import colorsys
import contextlib
import io
import os
import tempfile
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
VIEWPORT = {"width": 800, "height": 450}  # small: SwiftShader renders every pixel on the CPU


def skip_without_chromium() -> None:
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is absent (Debian: apt-get install chromium; .ci/run installs it)")


@contextlib.contextmanager
def chromium_page() -> Iterator[Any]:
    """A page of a fresh chromium profile (its own user-data folder), closed after."""
    skip_without_chromium()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as profile, sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True, viewport=VIEWPORT
        )
        try:
            yield context.pages[0] if context.pages else context.new_page()
        finally:
            context.close()


def screenshot(page: Any) -> np.ndarray:
    """The page as an (height, width, 3) array of RGB 0-255."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=90_000))).convert("RGB"))


def project(camera: Any, point_in_world: Any, width: int, height: int) -> tuple[float, float] | None:
    """The pixel (column, row) where ``point_in_world`` [m] appears, or None when behind the camera."""
    w, x, y, z = camera.wxyz
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    in_camera = rotation.T @ (np.asarray(point_in_world, dtype=float) - np.asarray(camera.position))
    if in_camera[2] <= 0.0:
        return None
    focal_px = (height / 2.0) / np.tan(camera.fov / 2.0)
    return (
        width / 2.0 + focal_px * in_camera[0] / in_camera[2],
        height / 2.0 + focal_px * in_camera[1] / in_camera[2],
    )


def hue_deg(rgb: tuple[int, int, int]) -> float:
    return 360.0 * colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))[0]


def pixels_of_hue(
    image: np.ndarray, centre_px: tuple[float, float], rgb: tuple[int, int, int], radius_px: int = 7,
    tolerance_deg: float = 14.0,
) -> int:  # fmt: skip
    """How many pixels within ``radius_px`` of ``centre_px`` have the hue of ``rgb`` (saturated ones
    only: shading changes a colour's brightness, not its hue; grey and white have none)."""
    column, row = round(centre_px[0]), round(centre_px[1])
    top, left = max(0, row - radius_px), max(0, column - radius_px)
    patch = image[top : row + radius_px + 1, left : column + radius_px + 1].reshape(-1, 3) / 255.0
    if patch.size == 0:
        return 0
    high, low = patch.max(axis=1), patch.min(axis=1)
    saturation = np.where(high > 0, (high - low) / np.maximum(high, 1e-9), 0.0)
    hues = np.array([360.0 * colorsys.rgb_to_hsv(*p)[0] for p in patch])
    distance = np.abs((hues - hue_deg(rgb) + 180.0) % 360.0 - 180.0)
    return int(np.count_nonzero((distance <= tolerance_deg) & (saturation > 0.3) & (high > 0.25)))
