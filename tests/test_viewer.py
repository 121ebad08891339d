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

from eval.rerun_blueprint import MapsInfo, blueprint
from eval.rerun_log import entity_counts
from eval.rerun_run import SERIES_TITLES, RunInfo, anchor_colours

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
WINDOW = (1600, 1000)
# Chromium as this machine's closed network wants it: no background connections, a fresh profile.
CHROMIUM_FLAGS = (
    "--headless=new --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking "
    "--disable-component-update --disable-sync --enable-unsafe-swiftshader"
).split()


def _runs() -> list[RunInfo]:
    runs = [RunInfo("nominal/fixed", "nominal", "fixed", seed=0, ate=0.02, series=["position_error", "R"])]
    for policy in ("fixed", "gating"):
        runs.append(RunInfo(f"case-b/{policy}", "case-b", policy, seed=0, ate=0.8, series=["R", "residual", "nis"]))
    for variant in ("rng", "rng-fp"):
        ent = f"case-b/novelty_gating/{variant}"
        runs.append(RunInfo(ent, "case-b", "novelty+gating", variant, 0, 0.1, ["position_error", "score", "R"]))
    return runs


def test_blueprint_groups_recording_policy_variant_and_shows_one_run_per_view() -> None:
    maps = MapsInfo("case-b", ["rng", "rng-fp"], [1, 2])
    bp = blueprint(_runs(), {"nominal": [1, 2], "case-b": [1, 2]}, maps, {"case-b"}, {"case-b"}, {"case-b": 0})
    top = bp.root_container
    assert [t.name for t in top.contents] == ["nominal", "case-b · seed 0", "maps (case-b)"]
    assert top.active_tab == 1  # opens where the map changed, on its novelty run
    case_b = top.contents[1]
    assert [v.name for v in case_b.contents] == ["fixed · ATE 0.800 m", "gating · ATE 0.800 m", "novelty+gating"]
    assert case_b.active_tab == 2
    novelty = case_b.contents[2]
    assert [v.name for v in novelty.contents] == ["rng · ATE 0.100 m", "rng-fp · ATE 0.100 m"]
    run = novelty.contents[1]
    (scene, summary), side = run.contents[0].contents, run.contents[1]
    me = "case-b/novelty_gating/rng-fp"
    assert all(c.startswith(("+ /case-b/", f"+ /{me}/")) for c in scene.contents)
    assert f"+ /{me}/path/**" in scene.contents and "+ /case-b/obstacles/**" in scene.contents
    assert summary.origin == f"{me}/summary"
    panels = side.contents[0].contents
    # Only the panels with data, each titled with its unit; the range error is the recording's.
    assert [p.name for p in panels] == [SERIES_TITLES[s] for s in ("position_error", "range_error", "score", "R")]
    assert [p.origin for p in panels][1] == "case-b/range_error"
    assert len(side.contents) == 2  # the CIRs below the panels
    maps_tab = top.contents[2]
    assert [t.name for t in maps_tab.contents] == ["e_total", "e_i per anchor · rng", "e_i per anchor · rng-fp"]
    overview = [v.origin for v in maps_tab.contents[0].contents]
    assert overview == ["maps/case-b/e_total/rng", "maps/case-b/e_total/rng-fp", "maps/case-b/truth"]


def test_the_demo_recording_has_every_run_s_path_errors_and_summary(small_demo: Path) -> None:
    """Read back with RrdReader: each run has its estimated path, its position-error series and its
    summary text, and the policies without a score have no score series (NaN, never a flat 0)."""
    import rerun.chunk as rc

    counts = entity_counts(small_demo / "demo.rrd")
    runs = {p.rsplit("/", 1)[0] for p in counts if p.endswith("/summary")}
    assert len(runs) >= 30, sorted(runs)
    for run in runs:
        assert f"{run}/path" in counts and f"{run}/estimate" in counts, run
        assert f"{run}/series/position_error/error" in counts, run  # every demo recording has its truth
        has_score = any(p.startswith(f"{run}/series/score/") for p in counts)
        assert has_score == ("novelty" in run or run.endswith("/residual")), run  # the policies that read one
    assert "/case-b/obstacles" in counts and "/case-b/range_error/anchor_1" in counts
    assert "/maps/case-b/e_i/rng/anchor_1" in counts and "/maps/case-b/truth" in counts
    chunk = next(
        c
        for c in rc.RrdReader(str(small_demo / "demo.rrd")).stream()
        if c.entity_path == "/case-b/novelty_gating/rng/summary"
    )
    batch = chunk.to_record_batch()
    text = str(batch.column(next(n for n in batch.schema.names if n.endswith(":text"))).to_pylist())
    assert "ATE RMSE" in text and "seed" in text and "NEES in band" in text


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
def test_the_web_viewer_opens_on_the_novelty_run_with_its_panels_drawn(small_demo: Path, tmp_path: Path) -> None:
    """The demo's recording in the web viewer opens on case B and its novelty run, and its panels
    (position error, range error, score, R, residual, NIS) draw their series within three minutes
    (in the whole suite on two cores, the software rasteriser has taken more than 90 s). The
    screenshot is kept beside the test's files (and copied to $EPSNODE_SCREENSHOT if set: the docs'
    figure)."""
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
        # The right half holds the six panels in three rows below the three rows of tabs, and the
        # CIRs below them: a drawn panel has an anchor's colour on many pixel rows (its legend
        # alone on a few). Each screenshot is a whole frame from the software rasteriser, which on
        # two cores slows the loading: look every 10 s.
        panels_box = (0.52, 0.15, 0.99, 0.74)
        deadline = time.monotonic() + 180.0
        img, rows = None, 0
        while True:
            time.sleep(10.0)
            try:
                driver.save_screenshot(str(shot))
                img = (matplotlib.image.imread(shot) * 255).astype(np.uint8)
                rows = _panel_rows(img, panels_box, colours)
            except TimeoutException:  # the renderer too busy to answer (10 s): try again
                img = None
            if rows >= 120 or time.monotonic() > deadline:
                break
        if img is None:  # not a fault of the page: a machine too slow for the software rasteriser now
            pytest.skip("the browser's renderer did not answer the last screenshot (chromedriver's timeout): "
                        "this machine is too slow for the web viewer now")  # fmt: skip
        assert img.std() > 20, "a blank page"
        assert rows >= 120, f"the run's panels are not drawn (pixel rows with an anchor's colour: {rows}); see {shot}"
        if os.environ.get("EPSNODE_SCREENSHOT"):
            shutil.copyfile(shot, os.environ["EPSNODE_SCREENSHOT"])
    finally:
        if driver is not None:
            driver.quit()
        os.killpg(server.pid, signal.SIGKILL)  # the CLI's web server runs in children of its own
        server.wait()
        log.close()
