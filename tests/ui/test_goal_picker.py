"""GoalPicker without a browser: build, set groups and goals from Python, callbacks, plan/execute
through user callbacks, click and rectangle events handled like viser delivers them."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("viser")

from pwkit.control import GoalGroup  # noqa: E402
from widgets.goal_picker import GoalPicker  # noqa: E402


def _scene(rng=None):
    rng = np.random.default_rng(0)
    table = np.stack(np.meshgrid(np.linspace(0.3, 0.8, 20), np.linspace(-0.3, 0.3, 20), [0.0]), -1).reshape(-1, 3)
    box = rng.uniform([0.48, -0.02, 0.0], [0.52, 0.02, 0.05], (60, 3))
    can = rng.uniform([0.58, 0.18, 0.0], [0.62, 0.22, 0.08], (60, 3))
    pts = np.concatenate([table, box, can])
    labels = np.concatenate([np.full(len(table), -1), np.zeros(60, int), np.ones(60, int)])
    return pts, labels


@pytest.fixture()
def picker():
    pts, labels = _scene()
    calls = {}

    def planner(points, groups):
        calls["plan"] = (points.shape, [g.indices.size for g in groups])
        idx = groups[0].indices
        pred = np.repeat(points[None], 3, 0)
        pred[:, idx] += np.linspace(0.0, 1.0, 3)[:, None, None] * groups[0].translation
        return {"predicted_points": pred, "ee_plan": "EE"}

    def executor(result):
        calls["exec"] = result["ee_plan"]
        return "REPORT"

    p = GoalPicker(pts, labels=labels, planner=planner, executor=executor, ignore_below_z=0.004)
    p.calls = calls
    yield p
    p.close()


def test_python_side_groups_goals_and_callbacks(picker):
    seen = []
    assert picker.on_change(seen.append) is not None
    g = picker.add_group(np.arange(400, 460))
    picker.set_goal(g, [0.1, 0.0, 0.0])
    assert len(seen) == 2 and seen[-1][0].translation[0] == pytest.approx(0.1)
    idx, goals = picker.goal_points()
    np.testing.assert_allclose(goals, picker.points[400:460] + [0.1, 0, 0], atol=1e-6)
    picker.value = [GoalGroup(np.arange(460, 520), translation=[0, 0.05, 0])]
    assert list(picker.selection) == list(range(460, 520))
    assert picker.url.startswith("http://127.0.0.1:")


def test_plan_and_execute_call_the_user_callbacks(picker):
    picker.add_group(np.arange(400, 460), translation=[0.1, 0.0, 0.0])
    result = picker.plan()
    assert picker.calls["plan"] == ((520, 3), [60])
    assert "rollout" in picker._nodes  # predicted flows drawn
    assert picker.execute() == "REPORT" and picker.calls["exec"] == "EE"
    picker.reset()
    assert picker.value == [] and picker.last_plan is None
    with pytest.raises(Exception, match="nothing selected"):
        picker.plan()
    assert result["ee_plan"] == "EE"


def test_click_event_selects_the_clicked_object(picker):
    # a ray from above through the box's centre: nearest pickable point -> its label's points
    ev = SimpleNamespace(ray_origin=(0.5, 0.0, 1.0), ray_direction=(0.0, 0.0, -1.0))
    picker._on_click(ev)
    assert list(picker.value[0].indices) == list(range(400, 460))
    # without labels, region growing finds the can
    picker.reset()
    picker._labels = None
    picker._on_click(SimpleNamespace(ray_origin=(0.6, 0.2, 1.0), ray_direction=(0.0, 0.0, -1.0)))
    sel = set(picker.value[0].indices)
    assert sel <= set(range(460, 520)) and len(sel) >= 50  # (a few sparse random points stay apart)


def test_rect_event_selects_points_in_the_rectangle(picker):
    # camera straight above the box looking down (OpenCV axes: z down the world, x along world x)
    cam = SimpleNamespace(position=np.array([0.5, 0.0, 1.0]), wxyz=np.array([0.0, 1.0, 0.0, 0.0]), fov=0.5, aspect=1.0)
    ev = SimpleNamespace(client=SimpleNamespace(camera=cam), screen_min=(0.45, 0.45), screen_max=(0.55, 0.55))
    picker._on_rect(ev)
    assert set(picker.value[0].indices) <= set(range(400, 460)) and len(picker.value[0].indices) > 30


def test_page_buttons_run_in_a_worker_and_keep_errors(picker):
    import time

    picker._guarded(picker.plan)  # nothing selected: the error is kept, not raised into viser
    t0 = time.monotonic()
    while picker._busy.is_set() and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    assert "nothing selected" in str(picker.last_error)


def test_dragging_a_gizmo_moves_the_groups_goal(picker):
    seen = []
    picker.on_change(seen.append)
    g = picker.add_group(np.arange(400, 460))
    c = picker.points[400:460].mean(0)
    # what viser passes on a drag: the handle (event.target) with its new position / orientation
    handle = SimpleNamespace(position=c + [0.0, -0.07, 0.0], wxyz=np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)]))
    picker._make_gizmo_cb(g)(SimpleNamespace(target=handle))
    grp = picker.value[g]
    np.testing.assert_allclose(grp.translation, [0.0, -0.07, 0.0], atol=1e-6)
    np.testing.assert_allclose(grp.rotation[:2, :2], [[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]], atol=1e-6)
    assert len(seen) == 2


def test_click_uses_the_segmenter_and_falls_back_to_region_growing(picker):
    picker._labels = None
    seen = []

    def segmenter(points, seed, pickable):
        seen.append(seed)
        return np.arange(400, 420) if len(seen) == 1 else None  # a mask, then "no image mask"

    picker.segmenter = segmenter
    ray = SimpleNamespace(ray_origin=(0.5, 0.0, 1.0), ray_direction=(0.0, 0.0, -1.0))
    picker._on_click(ray)
    assert list(picker.value[0].indices) == list(range(400, 420))
    picker.reset()
    picker._on_click(ray)  # the segmenter gave None: region growing finds the whole box
    assert len(seen) == 2 and set(picker.value[0].indices) <= set(range(400, 460)) and len(picker.value[0].indices) >= 50


class _SlowPlanner:
    """A planner that reports progress per iteration and honours Stop (as mppi_callback does)."""

    supports_progress = True

    def __init__(self, iterations=50, pause=0.02):
        import threading

        self.iterations, self.pause, self.ran = iterations, pause, 0
        self.started = threading.Event()

    def __call__(self, points, groups, *, progress=None):
        import time

        self.started.set()
        for it in range(self.iterations):
            time.sleep(self.pause)
            self.ran = it + 1
            if progress is not None and progress(it, self.iterations):
                break
        flows = np.repeat(points[None], 3, 0)
        flows[1:, groups[0].indices] += groups[0].translation
        return {"flows": flows[:, ::2], "ee_plan": np.tile(np.eye(4), (2, 1, 1))}


def test_background_plan_reports_progress_and_stops_between_iterations(picker):
    picker.planner = _SlowPlanner(iterations=200)
    bar = picker.progress_bar
    picker.add_group(np.arange(400, 460), translation=[0.1, 0.0, 0.0])
    assert picker.plan(background=True) is None  # returns at once: the kernel stays free
    assert picker.planner.started.wait(5)
    import time

    t0 = time.monotonic()
    while picker.planner.ran < 3 and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    picker.stop_button.click()  # Stop: ends the plan after the current iteration
    result = picker.wait_plan(timeout=10)
    assert 3 <= picker.planner.ran < 200 and picker.stopped_plan
    assert bar.max == 200 and bar.value == picker.planner.ran
    assert "planned in" in picker.controls.children[-1].value and "stopped early" in picker.controls.children[-1].value
    assert "rollout" in picker._nodes and "rollout_gripper" in picker._nodes  # flows over another point set drawn
    assert result["flows"].shape[1] == len(picker.points[::2])


def test_plan_button_under_the_view_plans_in_a_worker(picker):
    picker.planner = _SlowPlanner(iterations=3, pause=0.0)
    picker.add_group(np.arange(400, 460), translation=[0.0, 0.05, 0.0])
    picker.plan_button.click()
    res = picker.wait_plan(timeout=10)
    assert picker.planner.ran == 3 and not picker.stopped_plan and res is picker.last_plan
    assert picker.progress_bar.value == 3
    with pytest.raises(Exception, match="flows: expected shape"):
        picker._draw_rollout({"flows": np.zeros((1, 5, 3))})
