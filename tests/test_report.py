"""gvhc report: a self-contained HTML page that a real browser (headless Chromium, no network) renders
with every plot decoded; a Foxglove layout for the log's channels beside it."""

from __future__ import annotations

import asyncio
import base64
import io
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from PIL import Image

from gvhc.runtime.log_reader import read_log
from gvhc.replay.report import pair_verdicts, write_report
from tests.replay_helpers import gvhc, run_log

PLOTS = ["Joint positions: commanded vs measured", "Torques against their limits", "Peak torque per joint",
         "Tracking: velocity command vs measured", "Tracking: the policy's joint targets vs measured",
         "Base height and tilt", "Mode timeline and safety verdicts", "Tick timing"]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("report")
    log = run_log(d / "run.mcap", duration=3.0, schedule="stand@0,run@1")
    proc = gvhc("report", log, "--out", d / "report.html")
    assert proc.returncode == 0, proc.stderr
    assert "8 plots" in proc.stdout
    return log, d / "report.html"


class _Cdp:
    """The Chrome DevTools protocol over the browser's loopback WebSocket: enough to ask a page things."""

    def __init__(self, ws: websockets.ClientConnection) -> None:
        self.ws, self.id, self.session = ws, 0, None

    async def call(self, method: str, params: dict | None = None) -> dict:
        self.id += 1
        msg = {"id": self.id, "method": method, "params": params or {}}
        if self.session:
            msg["sessionId"] = self.session
        await self.ws.send(json.dumps(msg))
        while True:
            r = json.loads(await asyncio.wait_for(self.ws.recv(), 30))
            if r.get("id") == self.id:
                assert "error" not in r, r
                return r["result"]

    async def eval(self, expr: str):
        return (await self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True}))["result"]["value"]


async def _render(url: str, profile: Path) -> tuple[list, str, bytes]:
    """Open url in headless Chromium with the network made unreachable; (images as [complete,
    naturalWidth, naturalHeight], the DOM, a full-page PNG screenshot)."""
    chromium = shutil.which("chromium")
    assert chromium, "Debian chromium is missing (scripts/system-deps.sh installs it)"
    proc = subprocess.Popen(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--remote-debugging-port=0",
         f"--user-data-dir={profile}", "--proxy-server=127.0.0.1:9", "--host-resolver-rules=MAP * ~NOTFOUND",
         "--no-first-run", "--window-size=1400,1000", url],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and len(port_file.read_text().splitlines()) >= 2):
            assert time.monotonic() < deadline and proc.poll() is None, "chromium did not start"
            await asyncio.sleep(0.1)
        port, path = port_file.read_text().splitlines()[:2]
        async with websockets.connect(f"ws://127.0.0.1:{port}{path}", max_size=None) as ws:
            cdp = _Cdp(ws)
            pages = [t for t in (await cdp.call("Target.getTargets"))["targetInfos"] if t["type"] == "page"]
            cdp.session = (await cdp.call("Target.attachToTarget", {"targetId": pages[0]["targetId"],
                                                                     "flatten": True}))["sessionId"]
            # the first page target can still be about:blank (also "complete") while the file loads
            while (await cdp.eval("location.href") != url or await cdp.eval("document.readyState") != "complete"):
                assert time.monotonic() < deadline, "the page did not finish loading"
                await asyncio.sleep(0.1)
            images = json.loads(await cdp.eval(
                "JSON.stringify(Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.naturalHeight]))"))
            dom = await cdp.eval("document.documentElement.outerHTML")
            height = int(await cdp.eval("document.documentElement.scrollHeight"))
            await cdp.call("Emulation.setDeviceMetricsOverride",
                           {"width": 1400, "height": height, "deviceScaleFactor": 1, "mobile": False})
            shot = await cdp.call("Page.captureScreenshot", {"format": "png"})
            return images, dom, base64.b64decode(shot["data"])
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_report_renders_in_headless_chromium(report: tuple[Path, Path], tmp_path: Path) -> None:
    _, page = report
    text = page.read_text()
    assert not re.search(r"https?:", text), "the page must not reference anything on a network"
    assert not re.search(r"""(src|href)=["'](?!data:)""", text), "everything is inline"
    images, dom, png = asyncio.run(_render(page.as_uri(), tmp_path / "profile"))
    assert len(images) == len(PLOTS)
    assert all(ok and w >= 800 and h >= 150 for ok, w, h in images), images  # every PNG decoded by the browser
    for title in ["Run summary", *PLOTS]:
        assert f"<h2>{title}</h2>" in dom, title
    shot = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    assert shot.shape[0] > 3000 and shot.shape[1] == 1400
    non_white = (shot.min(axis=2) < 235).mean()
    plot_blue = (np.abs(shot - np.array([0x1F, 0x4E, 0x8C])).max(axis=2) < 30).sum()  # the measured-q lines
    assert non_white > 0.05, f"the screenshot is (nearly) blank: {non_white:.3f} of it is not white"
    assert plot_blue > 5000, plot_blue


def test_report_summary_and_every_safety_verdict(report: tuple[Path, Path]) -> None:
    log_path, page = report
    text = page.read_text()
    log = read_log(log_path)
    assert text.index("Run summary") < text.index("<img")  # the summary comes first
    for key in ("unitree_rl_gym_g1", "g1_29dof", "mujoco", "complete", "1500"):
        assert key in text, key
    verdicts = pair_verdicts(log.events, float(log.state["t"][0]), float(log.state["t"][-1] - log.state["t"][0]))
    onsets = [e for e in log.events if e["kind"] == "safety"]
    assert len(verdicts) == len(onsets) > 0
    assert text.count("<td>CLAMPED</td>") + text.count("<td>DAMP</td>") == len(onsets)
    for e in onsets:
        assert e["data"]["message"].replace("<", "&lt;") in text
    assert all(v["cleared"] == (v["ticks"] is not None) for v in verdicts)
    assert "STAND -&gt; RUN: schedule run@1" in text  # the mode changes with their reasons


def test_foxglove_layout_uses_the_log_channels(report: tuple[Path, Path]) -> None:
    log_path, page = report
    layout = json.loads(page.with_suffix(".foxglove.json").read_text())
    assert layout["content"]["type"] == "tabs"
    paths: list[str] = []
    panels: list[dict] = []

    def walk(node) -> None:
        if isinstance(node, dict):
            if "panelType" in node:
                panels.append(node)
            for k, v in node.items():
                if k in ("value", "topicPath") and isinstance(v, str):
                    paths.append(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(layout)
    channels = {"/state", "/command", "/policy", "/timing", "/mode", "/ground_truth", "/events"}
    assert {p.split(".")[0] for p in paths} <= channels
    assert {p.split(".")[0] for p in paths} >= {"/state", "/command", "/mode", "/timing", "/policy", "/events"}
    for p in paths:
        for i in map(int, re.findall(r"\[(\d+)\]", p)):
            assert i < 29, p
    assert sum(p.startswith("/state.q[") for p in paths) == 29 and sum(p.startswith("/command.q[") for p in paths) == 29
    assert sum(p.startswith("/policy.action[") for p in paths) == 12
    three_d = [p["config"] for p in panels if p["panelType"] == "ThreeDee"]
    assert len(three_d) == 1 and "/robot" in three_d[0]["topics"] and three_d[0]["followTf"] == "pelvis"
    assert {"Plot", "StateTransitions", "RawMessages"} <= {p["panelType"] for p in panels}


def test_report_of_a_cut_log_without_policy(tmp_path: Path) -> None:
    log = run_log(tmp_path / "stand.mcap", duration=1.5, schedule="stand@0", policy=False)
    cut = tmp_path / "cut.mcap"
    data = log.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.7)])
    res = write_report(cut, tmp_path / "cut.html", tmp_path / "cut.json")
    text = (tmp_path / "cut.html").read_text()
    assert "TRUNCATED" in text and "No policy ran" in text and "did not close the log" in text
    assert res.images == 6  # no tracking plots without a policy
    assert json.loads((tmp_path / "cut.json").read_text())["content"]["type"] == "tabs"
    proc = gvhc("report", tmp_path / "missing.mcap", "--out", tmp_path / "x.html")
    assert proc.returncode == 2 and "missing.mcap" in proc.stderr
