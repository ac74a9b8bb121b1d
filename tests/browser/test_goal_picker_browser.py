"""GoalPicker in a real browser: headless Chromium (Debian's) opens the live viser page, clicks
the pixel where the target object is drawn, and Python receives that object's points; then the
goal is typed into the page's panel and Plan is pressed in the page. The page has no Execute
button (the viser websocket is unauthenticated): Execute is the kernel-side ipywidgets button,
pressed here as Jupyter would deliver it, and the plan runs on SimFranka. Prints the
click-to-executed time as JSON (``-s`` shows it).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time

import numpy as np
import pytest

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("PWKIT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
VIEW_W, VIEW_H = 1000, 700


def _wait(cond, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture()
def browser_page():
    pw_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (no browser download needed)")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium chromium-driver)")
    profile = tempfile.mkdtemp(prefix="pwkit-chromium-")
    pw = pw_api.sync_playwright().start()
    ctx = None
    try:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": VIEW_W, "height": VIEW_H}, timeout=60_000,
        )  # fmt: skip
        page = ctx.pages[0] if ctx.pages else ctx.new_page()
        page.set_default_timeout(30_000)
        yield page
    finally:
        if ctx is not None:
            ctx.close()
        pw.stop()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture()
def scene():
    pytest.importorskip("mujoco")
    from pwkit.control import SimFranka
    from pwkit.plan import FollowGripperDynamics, MPPIConfig, MPPIPlanner
    from widgets.goal_picker import GoalPicker, mppi_callback

    robot = SimFranka(seed=0).connect()
    points, colors, bodies = robot.observe_points()
    planner = MPPIPlanner(FollowGripperDynamics(), MPPIConfig(num_samples=16, num_iterations=2, horizon=10))
    picker = GoalPicker(points, colors, planner=mppi_callback(planner, robot), driver=robot, ignore_below_z=0.004)
    try:
        yield robot, picker, bodies
    finally:
        picker.close()
        robot.disconnect()


def test_click_object_set_goal_plan_execute_in_browser(browser_page, scene):
    from pwkit.control import camera_matrix_from_viser, project_points

    robot, picker, bodies = scene
    page = browser_page
    page.goto(picker.url)
    page.wait_for_selector("canvas")
    page.get_by_text("Connected").wait_for()
    client = _wait(lambda: next(iter(picker.server.get_clients().values()), None), 30, "the page's websocket client")
    cam = client.camera
    _wait(lambda: cam.update_timestamp > 0, 30, "the page's camera state")
    time.sleep(1.0)  # first frames on a software WebGL renderer

    target = robot.object_body("obj0")
    obj = np.flatnonzero(bodies == target)
    obj_above = obj[picker.points[obj, 2] >= 0.004]
    T = camera_matrix_from_viser(cam.position, cam.wxyz)
    uv, _ = project_points(picker.points[obj_above], T, float(cam.fov), float(cam.aspect))
    u, v = np.median(uv, axis=0)
    box = page.locator("canvas").first.bounding_box()
    x, y = box["x"] + u * box["width"], box["y"] + v * box["height"]
    page.screenshot(path=os.path.join(tempfile.gettempdir(), "pwkit_goal_picker_before.png"))

    t_click = time.perf_counter()
    page.mouse.click(x, y)
    _wait(lambda: picker.value, 20, "a selection from the click")
    sel = picker.value[0].indices
    precision = np.isin(sel, obj).mean()
    recall = np.isin(obj_above, sel).mean()
    assert precision >= 0.9 and recall >= 0.7, (precision, recall, len(sel), len(obj_above))

    # the goal, typed into the page's panel: 6 cm along -y
    field = page.get_by_text("goal offset (m)").locator("xpath=ancestor::*[.//input][1]").locator("input")
    field.nth(1).fill("-0.06")
    field.nth(1).press("Enter")
    _wait(lambda: abs(picker.value[0].translation[1] + 0.06) < 1e-6, 20, "the goal typed in the page")

    page.get_by_role("button", name="Plan").click()
    _wait(lambda: picker.last_plan is not None or picker.last_error is not None, 120, "the plan")
    assert picker.last_error is None, picker.last_error
    assert "rollout" in picker._nodes or picker.last_plan["predicted_points"] is not None
    q_before = robot.state().q

    assert page.get_by_role("button", name="Execute").count() == 0  # the view cannot execute
    picker.execute_button.click()  # the notebook's Execute (an ipywidgets button, via the kernel)
    _wait(lambda: picker.last_report is not None or picker.last_error is not None, 120, "the execution")
    assert picker.last_error is None, picker.last_error
    t_done = time.perf_counter()
    rep = picker.last_report
    assert rep.n_sent == rep.n_references and not rep.stopped
    assert np.abs(robot.state().q - q_before).max() > 1e-3 or rep.n_references > 0
    page.screenshot(path=os.path.join(tempfile.gettempdir(), "pwkit_goal_picker_after.png"))
    print(json.dumps({
        "browser_click_to_executed_s": round(t_done - t_click, 3),
        "click_to_selection_s": round(picker.timings["pick"] - t_click, 3),
        "plan_s": round(picker.timings["plan_end"] - picker.timings["plan_start"], 3),
        "execute_s": round(picker.timings["execute_end"] - picker.timings["execute_start"], 3),
        "selection": {"points": int(len(sel)), "precision": round(float(precision), 3), "recall": round(float(recall), 3)},
        "execution": rep.summary(),
    }))  # fmt: skip
