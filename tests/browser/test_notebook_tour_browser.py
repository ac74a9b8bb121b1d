"""The notebook tour in a real browser: JupyterLab on a copy of notebooks/ (PWKIT_SMOKE=1), each
notebook opened in headless Chromium, Run All, then what a reader should see is asserted: no
error outputs and no noise (dead server URLs, "Server stopped", IFrame warnings), the static 3D
embeds hold their layers (the prediction layer's points in 03 and 04), the rerun viewer in 02
has loaded and opened the clip's recording, the widgets render, and notebook 05's printed
result. Screenshots of each notebook's views go to ``$PWKIT_ARTIFACTS/tour`` (default: a temp
folder; the path is printed).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("PWKIT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
NOTEBOOKS = sorted(p.name for p in (REPO / "notebooks").glob("0[0-6]_*.ipynb"))
# one notebook's Run All: SMOKE sizes take 10-60 s each on 2 idle cores, minutes under load
RUN_TIMEOUT_S = int(os.environ.get("PWKIT_TOUR_TIMEOUT", "420"))
NOISE = [
    (re.compile(r"Server stopped"), "viser's 'Server stopped'"),
    (re.compile(r"https?://(127\.0\.0\.1|localhost|0\.0\.0\.0):\d+"), "a temporary server's URL"),
    (re.compile(r"Consider using IPython\.display\.IFrame"), "IPython's IFrame warning"),
    (re.compile(r"Loading inline widget"), "rerun's loading banner"),
    (re.compile(r"Jupyter environment detected|\[Open3D INFO\]"), "Open3D's banner"),
]
_RESULTS: dict[str, dict] = {}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(cond, timeout: float, what: str, every: float = 0.25):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


class _Lab:
    """A JupyterLab server on a copy of the notebooks, with a REST helper."""

    def __init__(self, root: Path):
        self.root = root
        self.port = _free_port()
        self.token = os.urandom(12).hex()
        self.base = f"http://127.0.0.1:{self.port}"
        self.runtime = root / "runtime"
        settings = root / "lab-settings"
        tracker = settings / "@jupyterlab" / "notebook-extension"
        tracker.mkdir(parents=True)
        # every cell in the DOM (no virtual scrolling), so prompts and outputs can be read
        (tracker / "tracker.jupyterlab-settings").write_text(json.dumps({"windowingMode": "none"}))
        notif = settings / "@jupyterlab" / "apputils-extension"
        notif.mkdir(parents=True)
        (notif / "notification.jupyterlab-settings").write_text(
            json.dumps({"fetchNews": "false", "checkForUpdates": False})
        )
        env = dict(os.environ)
        env.update(
            PWKIT_SMOKE="1", PYTHONPATH=str(REPO) + os.pathsep + env.get("PYTHONPATH", ""), OMP_NUM_THREADS="1",
            MUJOCO_GL=env.get("MUJOCO_GL", "egl"), PYOPENGL_PLATFORM=env.get("PYOPENGL_PLATFORM", "egl"),
            RERUN_NOTEBOOK_ASSET="inline", JUPYTER_RUNTIME_DIR=str(self.runtime),
            JUPYTERLAB_SETTINGS_DIR=str(settings), JUPYTERLAB_WORKSPACES_DIR=str(root / "workspaces"),
        )  # fmt: skip
        self.log = open(root / "jupyter.log", "w")  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1", f"--port={self.port}",
               f"--ServerApp.root_dir={root / 'notebooks'}", f"--IdentityProvider.token={self.token}",
               "--ServerApp.open_browser=False", "--LabApp.news_url=", "--ServerApp.disable_check_xsrf=True"]  # fmt: skip
        if hasattr(os, "getuid") and os.getuid() == 0:
            cmd.append("--allow-root")
        self.proc = subprocess.Popen(
            cmd, cwd=root / "notebooks", env=env, stdout=self.log, stderr=subprocess.STDOUT
        )
        _wait(self._up, 90, "JupyterLab to start", every=0.5)

    def api(self, path: str, method: str = "GET"):
        req = urllib.request.Request(
            f"{self.base}{path}", method=method, headers={"Authorization": f"token {self.token}"}
        )
        with urllib.request.urlopen(req, timeout=10) as r:
            body = r.read()
        return json.loads(body) if body else None

    def _up(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(
                f"JupyterLab exited: {(self.root / 'jupyter.log').read_text()[-2000:]}"
            )
        try:
            return bool(self.api("/api/status"))
        except OSError:
            return False

    def session(self, name: str) -> dict | None:
        return next((s for s in self.api("/api/sessions") if s["path"].endswith(name)), None)

    def kernel_exec(self, kernel_id: str, code: str, timeout: float = 30) -> str:
        """Run ``code`` in the notebook's own kernel (a second client) and return its stdout."""
        from jupyter_client import BlockingKernelClient

        kc = BlockingKernelClient(connection_file=str(self.runtime / f"kernel-{kernel_id}.json"))
        kc.load_connection_file()
        kc.start_channels()
        try:
            kc.wait_for_ready(timeout=timeout)
            out: list[str] = []
            reply = kc.execute_interactive(code, timeout=timeout, output_hook=lambda m: out.append(
                m["content"].get("text", "") if m["msg_type"] == "stream" else ""))  # fmt: skip
            assert reply["content"]["status"] == "ok", reply["content"]
            return "".join(out)
        finally:
            kc.stop_channels()

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


@pytest.fixture(scope="module")
def tour():
    pw_api = pytest.importorskip(
        "playwright.sync_api", reason="pip install playwright (no browser download needed)"
    )
    pytest.importorskip("jupyterlab")
    pytest.importorskip("jupyter_client")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    if not (REPO / "data" / "samples" / "wds").is_dir():
        pytest.skip("no sample data: run `make samples`")
    root = Path(tempfile.mkdtemp(prefix="pwkit-tour-"))
    shutil.copytree(REPO / "notebooks", root / "notebooks")
    (root / "data").symlink_to(REPO / "data")  # the notebooks read ../data/samples
    shots = Path(os.environ.get("PWKIT_ARTIFACTS", root)) / "tour"
    shots.mkdir(parents=True, exist_ok=True)
    print(f"\nscreenshots in {shots}")
    lab = _Lab(root)
    pw = pw_api.sync_playwright().start()
    ctx = None
    try:
        ctx = pw.chromium.launch_persistent_context(
            str(root / "chromium"), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 900}, timeout=60_000,
        )  # fmt: skip
        page = ctx.pages[0] if ctx.pages else ctx.new_page()
        page.set_default_timeout(60_000)
        yield lab, page, shots
    finally:
        if ctx is not None:
            ctx.close()
        pw.stop()
        lab.stop()
        if "PWKIT_ARTIFACTS" not in os.environ:
            shutil.rmtree(root / "chromium", ignore_errors=True)


def _menu(page, menu: str, item: str) -> None:
    page.locator(".lm-MenuBar-item", has_text=menu).first.click()
    page.locator(".lm-Menu-item:visible", has_text=re.compile(rf"^{re.escape(item)}")).first.click()


PANEL = ".jp-NotebookPanel:not(.lm-mod-hidden)"  # the notebook in the current tab


def _prompts(page) -> list[str]:
    return page.locator(f"{PANEL} .jp-CodeCell .jp-InputPrompt").all_inner_texts()


def _run_notebook(lab: _Lab, page, name: str) -> tuple[dict, str]:
    """Open ``name``, Run All, wait until every code cell has run, save; returns the saved
    notebook and the kernel id."""
    # a workspace of its own (reset): no tab of an earlier notebook is restored beside it
    ws = re.sub(r"\W", "", Path(name).stem)
    page.goto(f"{lab.base}/lab/workspaces/{ws}/tree/{name}?reset&token={lab.token}")
    page.locator(f"{PANEL} .jp-Notebook .jp-Cell").first.wait_for()
    sess = _wait(lambda: lab.session(name), 60, f"a kernel session for {name}")
    kid = sess["kernel"]["id"]
    _wait(
        lambda: lab.api(f"/api/kernels/{kid}")["execution_state"] == "idle",
        90,
        "the kernel to be idle",
    )
    n_code = sum(
        c["cell_type"] == "code"
        for c in json.loads((lab.root / "notebooks" / name).read_text())["cells"]
    )
    _menu(page, "Run", "Run All Cells")

    def done():
        p = [t.strip() for t in _prompts(page)]
        return len(p) == n_code and all(re.fullmatch(r"\[\d+\]:", t) for t in p) and \
            lab.api(f"/api/kernels/{kid}")["execution_state"] == "idle"  # fmt: skip

    try:
        _wait(done, RUN_TIMEOUT_S, f"Run All of {name} to finish", every=1.0)
    except AssertionError:
        page.screenshot(path=str(lab.root / f"{Path(name).stem}_timeout.png"))
        raise AssertionError(
            f"{name}: Run All did not finish in {RUN_TIMEOUT_S} s; prompts {_prompts(page)}; "
            f"screenshot {lab.root / (Path(name).stem + '_timeout.png')}"
        ) from None
    path = lab.root / "notebooks" / name
    before = path.stat().st_mtime
    _menu(page, "File", "Save Notebook")
    _wait(lambda: path.stat().st_mtime != before, 30, f"{name} to be saved")
    time.sleep(0.5)
    return json.loads(path.read_text()), kid


def _outputs(nb: dict):
    for i, cell in enumerate(nb["cells"]):
        for out in cell.get("outputs", []):
            yield i, out


def _text(out: dict) -> str:
    if out["output_type"] == "stream":
        t = out["text"]
        return "".join(t) if isinstance(t, list) else t
    data = out.get("data", {})
    t = data.get("text/plain", "")
    return "".join(t) if isinstance(t, list) else t


def _noise(nb: dict) -> list[str]:
    """What a reader should not have to read: dead server URLs, "Server stopped", warnings."""
    found = []
    for i, out in _outputs(nb):
        text = _text(out)
        found += [f"cell {i}: {what}: {text[:300]!r}" for rx, what in NOISE if rx.search(text)]
        if out["output_type"] == "stream" and out["name"] == "stderr" and "Warning" in text:
            found.append(f"cell {i}: a warning: {text[:300]!r}")
    return found


def _embeds(nb: dict) -> list[dict]:
    """The viser scenes of every static embed in the saved outputs (`embedded_scene`)."""
    from pwkit.viz import embedded_scene

    scenes = []
    for _, out in _outputs(nb):
        h = out.get("data", {}).get("text/html")
        h = "".join(h) if isinstance(h, list) else (h or "")
        for m in re.finditer(r'srcdoc="([^"]*)"', h):
            page = html.unescape(m.group(1))
            if "__VISER_EMBED_DATA__" in page:
                scenes.append(embedded_scene(page))
    return scenes


def _screenshots(page, name: str, shots: Path) -> list[Path]:
    """Screenshot each output that holds a view (an IFrame or a widget)."""
    paths = []
    views = page.locator(
        f"{PANEL} .jp-OutputArea-output:has(iframe), {PANEL} .jp-OutputArea-output:has(.jupyter-widgets)"
    )
    for k in range(views.count()):
        v = views.nth(k)
        v.scroll_into_view_if_needed()
        time.sleep(4.0)  # software WebGL draws the first frames
        p = shots / f"{Path(name).stem}_view{k}.png"
        v.screenshot(path=str(p))
        paths.append(p)
    page.screenshot(path=str(shots / f"{Path(name).stem}_page.png"))
    return paths


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_in_the_browser_and_shows_its_views(tour, name):
    lab, page, shots = tour
    t0 = time.monotonic()
    nb, kid = _run_notebook(lab, page, name)
    run_s = time.monotonic() - t0
    errors = [
        (i, out.get("ename"), out.get("evalue"))
        for i, out in _outputs(nb)
        if out["output_type"] == "error"
    ]
    assert not errors, f"{name}: error outputs {errors}"
    assert (
        page.locator(f"{PANEL} .jp-OutputArea-output", has_text="Error displaying widget").count()
        == 0
    )
    noise = _noise(nb)
    if not name.startswith("05"):  # 05's own checks are the tests below
        assert not noise, f"{name}: {noise[0]}"
    scenes = _embeds(nb)
    widgets = page.locator(f"{PANEL} .jp-OutputArea-output .jupyter-widgets").count()
    result = {"run_s": round(run_s, 1), "embeds": len(scenes), "widgets": widgets}
    stem = name[:2]
    if stem == "00":
        assert len(scenes) == 1 and scenes[0]["/points"]["points"] > 0
    if stem in ("02",):
        assert len(scenes) >= 1 and scenes[0]["/clip/gt/scene"]["points"] > 0
        assert scenes[0].get("/clip/gt/flows", {}).get("points", 0) > 0, (
            "02's default clip shows no flows"
        )
        assert widgets >= 1, "the ClipBrowser widget did not render"
        printed = "".join(_text(o) for _, o in _outputs(nb))
        assert re.search(r"rerun recording of \S+: .*clip\.rrd \([\d.]+ MB", printed), (
            "no rerun recording written"
        )
        # SMOKE runs leave the notebook viewer out (SHOW_RERUN): its offline page inlines ~64 MB
        # of wasm, minutes to load on 2 cores. Without SMOKE, check that it opened the recording.
        state = None
        if "rerun_view" in lab.kernel_exec(kid, "print(' '.join(dir()))"):
            probe = "import json; print(json.dumps([rerun_view.ready, [type(e).__name__ for e in rerun_view.events]]))"

            def rerun_state():
                ready, events = json.loads(lab.kernel_exec(kid, probe).strip().splitlines()[-1])
                return (ready, events) if ready and events else None

            state = _wait(
                rerun_state,
                300,
                "the rerun viewer to load and open the clip's recording",
                every=2.0,
            )
        result["rerun"] = state
    if stem in ("03", "04"):
        assert len(scenes) == 1, f"{name}: {len(scenes)} 3D views (one expected)"
        s = scenes[0]
        for layer in ("gt", "pred", "error"):
            node = s.get(f"/clip/{layer}/scene", {})
            assert (
                node.get("type") == "PointCloudMessage" and node["points"] > 0 and node["visible"]
            ), (layer, node)
        result["pred_points"] = s["/clip/pred/scene"]["points"]
    if stem == "05":
        views = [
            o
            for _, o in _outputs(nb)
            if "application/vnd.jupyter.widget-view+json" in o.get("data", {})
        ]
        assert views, "05 displayed no widget (the GoalPicker's Execute bar)"
        result["05_live_widgets"] = widgets
        printed = "".join(_text(o) for _, o in _outputs(nb))
        # the goal cell prints how far the goal is ("... cm away"), the result cell where the
        # box ended ("box: moved X cm; Y cm from the goal; success: ...")
        start = re.search(r"([\d.]+) cm away", printed)
        m = re.search(r"moved ([\d.]+) cm; ([\d.]+) cm from the goal; success: (True|False)", printed)
        result["05_noise"] = _noise(nb)
        result["05"] = {
            "printed": m.groups()[:2] if m else None,
            "success": m.group(3) == "True" if m else None,
            "start_cm": float(start.group(1)) if start else None,
        }
    result["screenshots"] = [str(p) for p in _screenshots(page, name, shots)]
    _RESULTS[name] = result
    print(json.dumps({name: result}))
    lab.api(f"/api/kernels/{kid}", method="DELETE")  # free the CPU for the next notebook


def test_notebook_05_default_run_moves_the_object_nearer_its_goal(tour):
    """Reads 05's printed result (``obj0: moved X cm; Y cm from the goal``)."""
    name = next(n for n in NOTEBOOKS if n.startswith("05"))
    if name not in _RESULTS:
        pytest.skip(
            "run together with test_notebook_runs_in_the_browser_and_shows_its_views[05...]"
        )
    r = _RESULTS[name]["05"]
    assert r["printed"] is not None, "05 printed no 'moved ... cm; ... cm from the goal' line"
    assert r["start_cm"] is not None, "05 printed no '... cm away' goal line"
    moved_cm, left_cm = map(float, r["printed"])
    assert left_cm < r["start_cm"] - 1.0, (
        f"the object ended {left_cm} cm from its goal, {r['start_cm']:.1f} cm at the start"
    )
    assert r["success"], f"05's default run did not report success ({left_cm} cm from the goal)"


def test_rerun_notebook_viewer_receives_the_clip(tour):
    """The rerun notebook viewer (what 02 shows without SMOKE), on a small synthetic clip in a
    notebook written here: the page loads the offline viewer, which reports the recording
    `pwkit.viz.rerun_notebook` logged into it."""
    lab, page, shots = tour
    cells = [
        "from pwkit import data, viz\n"
        "clip = data.synthetic_clip(points_per_camera=100, rng=0)\n"
        "content = viz.content_from_sample(clip, robot_surface=data.synthetic_robot_surface(clip))",
        "rerun_view = viz.rerun_notebook(content, height=400)",
    ]
    nb = {
        "cells": [{"cell_type": "code", "execution_count": None, "id": f"c{i}", "metadata": {},
                   "outputs": [], "source": c} for i, c in enumerate(cells)],
        "metadata": {"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"}},
        "nbformat": 4, "nbformat_minor": 5,
    }  # fmt: skip
    name = "zz_rerun_viewer.ipynb"
    (lab.root / "notebooks" / name).write_text(json.dumps(nb))
    saved, kid = _run_notebook(lab, page, name)
    assert not [o for _, o in _outputs(saved) if o["output_type"] == "error"]
    probe = "import json; print(json.dumps([rerun_view.ready, [type(e).__name__ for e in rerun_view.events]]))"

    def state():
        ready, events = json.loads(lab.kernel_exec(kid, probe).strip().splitlines()[-1])
        return (ready, events) if ready and events else None

    ready, events = _wait(
        state, 300, "the rerun viewer to load and report the recording", every=3.0
    )
    print(json.dumps({"rerun_viewer": {"ready": ready, "events": events}}))
    time.sleep(3.0)
    page.screenshot(path=str(shots / "rerun_viewer.png"))
    lab.api(f"/api/kernels/{kid}", method="DELETE")


def test_notebook_05_output_is_quiet_and_its_views_stay_alive(tour):
    name = next(n for n in NOTEBOOKS if n.startswith("05"))
    if name not in _RESULTS:
        pytest.skip(
            "run together with test_notebook_runs_in_the_browser_and_shows_its_views[05...]"
        )
    assert _RESULTS[name]["05_live_widgets"] >= 1, (
        "after Run All no GoalPicker widget is left on the page"
    )
    assert not _RESULTS[name]["05_noise"], _RESULTS[name]["05_noise"][0]
