"""Headless Chromium (Debian's chromium + chromium-driver, driven by selenium) for the viewer's
browser tests and the docs' screenshots. No browser is downloaded: :func:`missing` says what is
absent, and the tests skip with that reason."""

from __future__ import annotations

import importlib.util
import io
import shutil
import time

import numpy as np

CHROMIUM = ("chromium", "chromium-browser")
DRIVER = ("chromedriver", "chromium-driver")


def _which(names) -> str | None:
    for name in names:
        path = shutil.which(name)
        if path:
            return path
    return None


def missing() -> str | None:
    """Why the browser tests cannot run here (None when they can)."""
    if importlib.util.find_spec("viser") is None:
        return "the view extra is not installed (pip install 'rdpe-torch[view]')"
    if importlib.util.find_spec("selenium") is None:
        return "selenium is not installed (pip install selenium)"
    if _which(CHROMIUM) is None or _which(DRIVER) is None:
        return "no chromium / chromedriver on PATH (apt-get install chromium chromium-driver)"
    return None


def open_browser(url: str, width: int = 1280, height: int = 800):
    """A headless Chromium at ``url``, its WebGL canvas loaded."""
    from selenium import webdriver  # noqa: PLC0415
    from selenium.webdriver.chrome.service import Service  # noqa: PLC0415

    options = webdriver.ChromeOptions()
    options.binary_location = _which(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={width},{height}",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(_which(DRIVER)), options=options)
    driver.set_window_size(width, height)
    driver.get(url)
    canvas(driver)
    return driver


def canvas(driver, timeout: float = 60.0):
    from selenium.webdriver.common.by import By  # noqa: PLC0415

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = driver.find_elements(By.TAG_NAME, "canvas")
        if found and found[0].size["width"] > 100:
            return max(found, key=lambda c: c.size["width"] * c.size["height"])
        time.sleep(0.2)
    raise TimeoutError("the viewer's canvas did not appear")


def screenshot(driver) -> np.ndarray:
    """The page as an ``[H, W, 3]`` uint8 array."""
    import imageio.v2 as imageio  # noqa: PLC0415

    return np.asarray(imageio.imread(io.BytesIO(driver.get_screenshot_as_png())))[..., :3]


def wait_for(predicate, timeout: float = 30.0, every: float = 0.1) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(every)
    return bool(predicate())
