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


def _open_picker(page, picker):
    """Open the picker's page and wait until it is connected and has sent its camera."""
    page.goto(picker.url)
    page.wait_for_selector("canvas")
    page.get_by_text("Connected").wait_for()
    client = _wait(lambda: next(iter(picker.server.get_clients().values()), None), 30, "the page's websocket client")
    cam = client.camera
    _wait(lambda: cam.update_timestamp > 0, 30, "the page's camera state")
    time.sleep(1.0)  # first frames on a software WebGL renderer
    return cam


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
    cam = _open_picker(page, picker)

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


@pytest.fixture()
def push_scene():
    """Notebook 05's planner on push task seed 2 (05 itself now opens seed 102), the shipped sample world model,
    MPPI 32 x 6 in the table plane, SimFranka executing, the picker served the same way."""
    pytest.importorskip("mujoco")
    import torch

    from pwkit import load_model
    from pwkit.control import SimFranka
    from pwkit.plan import MPPIConfig
    from pwkit.robot import IKSolver
    from pwkit.sim import TabletopEnv
    from pwkit.tasks import PLANAR_PUSH, color_points, make_task, observe_points, setup_env
    from widgets.goal_picker import GoalPicker, world_model_callback

    torch.set_num_threads(1)
    seed = 2
    ik = IKSolver()
    task = make_task("push", seed)
    env = TabletopEnv(scene=task.scene)
    setup_env(env, task, ik)
    robot = SimFranka(env, plan_dt=2 * env.dt, settle_s=0.0).connect()
    points, bodies, cams = observe_points(env, rng=seed)
    model = load_model(os.path.join(os.path.dirname(__file__), "..", "..", "data", "samples", "checkpoints",
                                    "tiny-droid-sim", "model-last.pt"))  # fmt: skip
    config = MPPIConfig(num_samples=32, num_iterations=6, horizon=30, action_mask=PLANAR_PUSH)
    planner = world_model_callback(model, cams, robot, config, ik=ik, rng=1000 * seed)
    picker = GoalPicker(points, color_points(points, cams), planner=planner, driver=robot, ignore_below_z=0.004)
    try:
        yield task, env, robot, picker, bodies
    finally:
        picker.close()
        robot.disconnect()
        env.close()


@pytest.mark.slow
def test_click_plan_through_the_world_model_execute_moves_the_object_to_its_goal(browser_page, push_scene):
    """Done-when of the click-plan-execute issue: a click in the page, the goal typed in its panel,
    Plan pressed in the page (the shipped world model, in a worker thread), Execute through the
    kernel-side button on SimFranka, and the box ends nearer its goal (success within 3 cm)."""
    from pwkit.control import camera_matrix_from_viser, project_points
    from pwkit.tasks import object_position, task_distance, task_success

    task, env, robot, picker, bodies = push_scene
    page = browser_page
    cam = _open_picker(page, picker)

    obj = np.flatnonzero(bodies == env.info.object_bodies[task.target])
    obj_above = obj[picker.points[obj, 2] >= 0.004]
    T = camera_matrix_from_viser(cam.position, cam.wxyz)
    uv, _ = project_points(picker.points[obj_above], T, float(cam.fov), float(cam.aspect))
    u, v = np.median(uv, axis=0)
    box = page.locator("canvas").first.bounding_box()
    t_click = time.perf_counter()
    page.mouse.click(box["x"] + u * box["width"], box["y"] + v * box["height"])
    _wait(lambda: picker.value, 20, "a selection from the click")
    sel = picker.value[0].indices
    precision, recall = np.isin(sel, obj).mean(), np.isin(obj_above, sel).mean()
    assert precision >= 0.9 and recall >= 0.7, (precision, recall, len(sel), len(obj_above))

    # the task's goal, typed into the page's panel (x and y of the centroid offset, m)
    offset = task.goal_xyz - object_position(env, task)
    field = page.get_by_text("goal offset (m)").locator("xpath=ancestor::*[.//input][1]").locator("input")
    for k in (0, 1):
        field.nth(k).fill(f"{offset[k]:.3f}")
        field.nth(k).press("Enter")
    _wait(lambda: np.abs(picker.value[0].translation[:2] - offset[:2]).max() < 1e-3, 20, "the goal typed in the page")

    d0 = task_distance(env, task)
    page.get_by_role("button", name="Plan").click()
    _wait(lambda: picker.last_plan is not None or picker.last_error is not None, 600, "the world-model plan")
    assert picker.last_error is None, picker.last_error
    t_planned = time.perf_counter()
    assert "rollout" in picker._nodes  # the predicted flows are drawn before anything moves
    page.get_by_text("planned in").wait_for()  # the plan time is shown in the page
    plan = picker.last_plan
    sel_m = plan["flow_groups"][0].indices
    predicted = np.linalg.norm(plan["flows"][-1, sel_m].mean(0) - plan["flows"][0, sel_m].mean(0))

    picker.execute_button.click()
    _wait(lambda: picker.last_report is not None or picker.last_error is not None, 120, "the execution")
    assert picker.last_error is None, picker.last_error
    d1 = task_distance(env, task)
    page.screenshot(path=os.path.join(tempfile.gettempdir(), "pwkit_goal_picker_world_model_after.png"))
    print(json.dumps({
        "click_to_plan_s": round(t_planned - t_click, 2),
        "plan_s": round(picker.timings["plan_end"] - picker.timings["plan_start"], 2),
        "predicted_object_motion_cm": round(float(predicted) * 100, 2),
        "distance_to_goal_cm": {"before": round(d0 * 100, 2), "after": round(d1 * 100, 2)},
        "success": bool(task_success(env, task)),
    }))  # fmt: skip
    assert predicted > 0.02  # the model predicts the push
    assert d1 < d0 - 0.03  # the box moved toward its goal
