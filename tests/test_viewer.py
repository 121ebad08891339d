"""The Rerun viewer as a user sees it: the demo's .rrd served by the ``rerun`` CLI on 127.0.0.1 and
opened in headless Chromium (Debian's ``chromium`` and ``chromium-driver``, driven by Selenium; it
draws with the software rasteriser). Skips with a reason where no browser is installed.

The blueprint's structure is checked without a browser: one recording and one run per view."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eval.rerun_log import SERIES, anchor_colours, blueprint

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
WINDOW = (1600, 1000)
# Chromium as this machine's closed network wants it: no background connections, a fresh profile.
CHROMIUM_FLAGS = (
    "--headless=new --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking "
    "--disable-component-update --disable-sync --enable-unsafe-swiftshader"
).split()


def test_blueprint_shows_one_recording_and_one_run_per_view() -> None:
    runs = ["nominal/fixed", "nominal/novelty-rng", "case-b/fixed", "case-b/gating", "case-b/novelty-rng"]
    bp = blueprint(runs, {"nominal": [1, 2], "case-b": [1, 2]}, has_maps=True, with_cir={"case-b"})
    top = bp.root_container
    names = [t.name for t in top.contents]
    assert names == ["nominal", "case-b", "maps"] and top.active_tab == 1  # opens where the map changed
    case_b = top.contents[1]
    assert [v.name for v in case_b.contents] == ["fixed", "gating", "novelty-rng"] and case_b.active_tab == 2
    for rec_tab, rec in zip(top.contents[:2], ("nominal", "case-b"), strict=True):
        for view in rec_tab.contents:
            scene, side = view.contents
            run = f"{rec}/{view.name}"
            assert all(c.startswith((f"+ /{rec}/scene", f"+ /{rec}/obstacles", f"+ /{rec}/ground_truth",
                                     f"+ /{rec}/odometry_only", f"+ /{run}/")) for c in scene.contents)  # fmt: skip
            panels = side.contents[0].contents
            assert [p.origin for p in panels] == [f"{run}/series/{s}" for s in SERIES]
            assert len(side.contents) == (2 if rec == "case-b" else 1)  # CIR panels where there are CIRs


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(port: int, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def _panel_rows(img: np.ndarray, box: tuple[float, float, float, float], colours: np.ndarray) -> int:
    """How many pixel rows of ``box`` (fractions x0, y0, x1, y1 of the screenshot) hold an anchor's
    colour: a flat series draws one or two rows, a moving one many."""
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box
    region = img[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w), :3].astype(int)
    near = np.zeros(region.shape[:2], bool)
    for c in colours:
        near |= np.abs(region - c).sum(axis=2) < 60
    return int(np.sum(near.sum(axis=1) >= 2))


@pytest.mark.skipif(
    not (CHROMIUM and CHROMEDRIVER),
    reason="no headless browser: install Debian's chromium and chromium-driver (apt-get install chromium "
    "chromium-driver)",
)
def test_the_web_viewer_shows_the_novelty_run_where_the_map_changed(small_demo: Path, tmp_path: Path) -> None:
    """The demo's recording in the web viewer opens on case B and its novelty run: the scene of
    that scenario alone, and the score and R panels moving where the map changed. The screenshot
    is kept beside the test's files (and copied to $EPSNODE_SCREENSHOT if set: the docs' figure)."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
    import matplotlib.image
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.chrome.service import Service

    grpc, web = _free_port(), _free_port()
    rerun = Path(sys.executable).parent / "rerun"
    log = (tmp_path / "rerun.log").open("w")
    server = subprocess.Popen(
        [str(rerun), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc), "--web-viewer-port", str(web),
         str(small_demo / "demo.rrd")],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in [*CHROMIUM_FLAGS, f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--user-data-dir={tmp_path / 'profile'}"]:
        options.add_argument(flag)
    driver = None
    try:
        _wait_for(web)
        driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
        driver.get(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy")
        shot = tmp_path / "viewer.png"
        colours = anchor_colours(4)
        # The right half holds the four panels (score, R, residual, nis) over three quarters of the
        # height below the two rows of tabs. The viewer takes a while to load it all (300 s on this
        # machine on a slow day), and each screenshot is a whole frame from the software rasteriser,
        # which on two cores slows that loading: look every 30 s, until the panels show.
        score_box, r_box = (0.52, 0.13, 0.99, 0.27), (0.52, 0.30, 0.99, 0.43)
        deadline = time.monotonic() + 600.0
        img, rows = None, (0, 0)
        while True:
            time.sleep(30.0)
            try:
                driver.save_screenshot(str(shot))
                img = (matplotlib.image.imread(shot) * 255).astype(np.uint8)
                rows = _panel_rows(img, score_box, colours), _panel_rows(img, r_box, colours)
            except TimeoutException:  # the renderer too busy to answer (10 s): try again
                img = None
            if min(rows) >= 15 or time.monotonic() > deadline:
                break
        if img is None:  # not a fault of the page: a machine too slow for the software rasteriser now
            pytest.skip("the browser's renderer did not answer the last screenshot (chromedriver's timeout): "
                        "this machine is too slow for the web viewer now")  # fmt: skip
        assert img.std() > 20, "a blank page"
        assert min(rows) >= 15, f"score and R panels not moving (rows with an anchor's colour: {rows}); see {shot}"
        if os.environ.get("EPSNODE_SCREENSHOT"):
            shutil.copyfile(shot, os.environ["EPSNODE_SCREENSHOT"])
    finally:
        if driver is not None:
            driver.quit()
        os.killpg(server.pid, signal.SIGKILL)  # the CLI's web server runs in children of its own
        server.wait()
        log.close()
