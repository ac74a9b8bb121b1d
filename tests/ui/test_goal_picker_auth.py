"""A foreign websocket client cannot move the arm through the GoalPicker's viser server.

viser's websocket takes any client from any Origin without authentication. The client here is a
plain ``websockets`` connection (a forged Origin, viser's subprotocol) that speaks viser's own
protocol: it decodes the GUI the server sends (zstd-compressed msgpack) and sends what viser's
page sends when a button is pressed (``GuiUpdateMessage {uuid, updates: {value: true}}``, and
``GuiButtonHoldMessage``) for every GUI element it is shown. Plan, pressed this way, does run (so
the messages are the real ones); nothing executes, because execution is reachable only from the
kernel (``picker.execute()`` / the ipywidgets Execute button).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytest.importorskip("viser")
websockets_sync = pytest.importorskip("websockets.sync.client")
msgspec = pytest.importorskip("msgspec")
zstandard = pytest.importorskip("zstandard")

from widgets.goal_picker import GoalPicker  # noqa: E402


class RecordingDriver:
    """Stands in for a FrankaDriver: records every call that could move the arm."""

    def __init__(self) -> None:
        self.moves: list[str] = []
        self.stops = 0

    def execute_ee_plan(self, plan, **kw):
        self.moves.append("execute_ee_plan")
        return {"n_sent": len(plan)}

    def execute_joint_plan(self, plan, **kw):
        self.moves.append("execute_joint_plan")
        return {"n_sent": len(plan)}

    def execute(self, *a, **kw):
        self.moves.append("execute")

    def move_to_joints(self, *a, **kw):
        self.moves.append("move_to_joints")

    def recover_into_limits(self, *a, **kw):
        self.moves.append("recover_into_limits")

    def stop(self) -> None:  # holds the arm still: allowed from the view
        self.stops += 1


def _scene():
    rng = np.random.default_rng(0)
    table = np.stack(np.meshgrid(np.linspace(0.3, 0.8, 10), np.linspace(-0.3, 0.3, 10), [0.0]), -1).reshape(-1, 3)
    box = rng.uniform([0.48, -0.02, 0.0], [0.52, 0.02, 0.05], (40, 3))
    return np.concatenate([table, box])


@pytest.fixture()
def picker():
    driver = RecordingDriver()
    plans = []

    def planner(points, groups):
        plans.append(len(groups))
        return {"ee_plan": np.tile(np.eye(4), (3, 1, 1)), "predicted_points": np.repeat(points[None], 3, 0)}

    p = GoalPicker(_scene(), planner=planner, driver=driver)
    p.driver_log, p.plans = driver, plans
    try:
        yield p
    finally:
        p.close()


def _decode(frame: bytes) -> list[dict]:
    """viser's server -> client frame: [u64 msgpack size][u64 zstd size][zstd msgpack]..."""
    n_comp = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_comp], max_output_size=1 << 26)
    return list(msgspec.msgpack.decode(inner)["messages"])


def _connect(port: int):
    import viser

    return websockets_sync.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
        origin="http://evil.example", open_timeout=10, max_size=1 << 26,
    )  # fmt: skip


def _read_gui(ws, seconds: float = 1.5) -> dict[str, dict]:
    """Every GUI element the server shows this client: uuid -> its creation message."""
    gui: dict[str, dict] = {}
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        try:
            frame = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        if isinstance(frame, bytes):
            for m in _decode(frame):
                if m.get("type", "").startswith("Gui") and "uuid" in m and "props" in m:
                    gui[m["uuid"]] = m
    return gui


def test_foreign_websocket_client_cannot_trigger_execution(picker):
    picker.add_group(np.arange(100, 140), translation=[0.0, -0.05, 0.0])
    picker.plan()  # a plan is ready: the worst case
    assert picker.plans == [1]
    with _connect(picker.port) as ws:
        # like viser's page: report a camera (viser registers a client on its first camera message)
        ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.2, 0.0, 0.8], "fov": 0.9,
            "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0.5, 0.0, 0.0],
            "up_direction": [0.0, 0.0, 1.0],
        }))  # fmt: skip
        gui = _read_gui(ws)
        labels = {m["props"].get("label") for m in gui.values()}
        assert {"Plan", "Stop", "Reset"} <= labels, labels
        assert not any("exec" in str(lab).lower() for lab in labels), labels  # no Execute in the view
        buttons = [u for u, m in gui.items() if m["type"] == "GuiButtonMessage"]
        plan_uuid = next(u for u in buttons if gui[u]["props"]["label"] == "Plan")

        # pressing Plan the way viser's page does works: the protocol here is the real one
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": plan_uuid, "updates": {"value": True}}))
        t0 = time.monotonic()
        while len(picker.plans) < 2 and time.monotonic() - t0 < 10:
            time.sleep(0.02)
        assert len(picker.plans) == 2, "the foreign client's Plan press did not arrive"
        picker.wait_idle(10)

        # now press, hold and poke everything the page shows, one at a time (each press waits
        # for the previous action to finish, so none is skipped as "busy")
        for uuid, m in gui.items():
            if m["props"].get("label") == "Reset":
                continue  # keep the plan in place: the worst case
            ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))
            if m["type"] == "GuiButtonMessage":
                ws.send(msgspec.msgpack.encode({"type": "GuiButtonHoldMessage", "uuid": uuid, "frequency": 10.0}))
            time.sleep(0.3)
            picker.wait_idle(10)
    time.sleep(0.3)
    assert picker.driver_log.moves == [], picker.driver_log.moves
    assert picker.last_report is None
    assert picker.driver_log.stops >= 1  # Stop (holding still) is reachable from the view


def test_execution_comes_through_the_kernel(picker):
    pytest.importorskip("ipywidgets")
    picker.add_group(np.arange(100, 140), translation=[0.0, -0.05, 0.0])
    with pytest.raises(Exception, match="no plan yet"):
        picker.execute()
    picker.plan()
    picker.execute_button.click()  # what Jupyter delivers when the notebook's Execute is pressed
    picker.wait_idle(10)
    assert picker.last_error is None and picker.driver_log.moves == ["execute_ee_plan"]
    assert "executed" in picker.controls.children[-1].value
    picker.stop_button.click()
    assert picker.driver_log.stops == 1
    picker.execute()  # the Python call
    assert picker.driver_log.moves == ["execute_ee_plan"] * 2


def test_execute_refuses_a_plan_whose_goals_changed(picker):
    picker.add_group(np.arange(100, 140), translation=[0.0, -0.05, 0.0])
    picker.plan()
    picker.set_goal(0, [0.0, 0.05, 0.0])  # e.g. from any viser client, after the plan was previewed
    with pytest.raises(Exception, match="goals changed after the last plan"):
        picker.execute()
    assert picker.driver_log.moves == []
    picker.plan()
    picker.execute()
    assert picker.driver_log.moves == ["execute_ee_plan"]


def test_threads_left_behind_are_daemons(picker):
    assert all(t.daemon for t in threading.enumerate() if t.name.startswith("goal-picker"))
