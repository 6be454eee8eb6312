"""Veo video generation: the request, polling and download logic against a local stub of the Gemini API
(127.0.0.1, started by the test), its failure modes, the key's confinement, and `gvhc generate-video`."""

from __future__ import annotations

import base64
import json
import logging
import os
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from gvhc.offline.backends import read_frames
from gvhc.offline.video_source import PollPolicy, VeoOptions, VideoSourceError, api_key_from_env, generate_video
from tests.conftest import ROOT

KEY = "test-key-0123456789-SECRET"
OP = "models/veo-3.1-generate-preview/operations/op42"


class Stub:
    """A Gemini API look-alike: predictLongRunning -> operation; operation GET -> running N times, then a
    scripted final answer; files/...:download -> the video bytes (optionally via a redirect elsewhere)."""

    def __init__(self, video: bytes, running: int = 2, final: dict | None = None, post_status: int = 200,
                 flaky_polls: int = 0, redirect_to: str | None = None):
        self.video, self.running, self.final, self.post_status = video, running, final, post_status
        self.flaky, self.redirect_to = flaky_polls, redirect_to
        self.requests: list[tuple[str, str, dict, bytes]] = []
        stub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _reply(self, code, body, ctype="application/json", headers=()):
                data = body if isinstance(body, bytes) else json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(data)))
                for k, v in headers:
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self):
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                stub.requests.append(("POST", self.path, dict(self.headers), body))
                if stub.post_status != 200:
                    return self._reply(stub.post_status, {"error": {"code": stub.post_status, "message":
                                                                    "Image is not supported for this model."}})
                self._reply(200, {"name": OP} if stub.running else {"name": OP, **stub.done()})

            def do_GET(self):
                stub.requests.append(("GET", self.path, dict(self.headers), b""))
                if self.path == f"/v1beta/{OP}":
                    polls = sum(1 for r in stub.requests if r[1] == self.path)
                    if polls <= stub.flaky:
                        return self._reply(503, {"error": {"message": "try again"}})
                    if polls <= stub.flaky + stub.running - 1:
                        return self._reply(200, {"name": OP, "done": False})
                    return self._reply(200, {"name": OP, **stub.done()})
                if self.path.startswith("/v1beta/files/vid1:download"):
                    if stub.redirect_to:
                        return self._reply(302, b"", headers=[("Location", stub.redirect_to)])
                    return self._reply(200, stub.video, "video/mp4")
                if self.path == "/blob/vid1.mp4":
                    return self._reply(200, stub.video, "video/mp4")
                self._reply(404, {"error": {"message": "no such path"}})

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def done(self) -> dict:
        if self.final is not None:
            return {"done": True, **self.final}
        uri = f"{self.url}/v1beta/files/vid1:download?alt=media"
        return {"done": True, "response": {"@type": "type.googleapis.com/google.ai.generativelanguage.v1beta."
                                           "PredictLongRunningResponse",
                                           "generateVideoResponse": {"generatedSamples": [{"video": {"uri": uri}}]}}}

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture(scope="module")
def mp4(tmp_path_factory) -> bytes:
    import imageio.v2 as iio

    p = tmp_path_factory.mktemp("v") / "gen.mp4"
    with iio.get_writer(p, fps=8, codec="libx264", macro_block_size=16) as w:
        for i in range(4):
            w.append_data(np.full((32, 48, 3), 40 * i, np.uint8))
    return p.read_bytes()


@pytest.fixture
def image(tmp_path) -> Path:
    import imageio.v2 as iio

    p = tmp_path / "g1.png"
    iio.imwrite(p, np.arange(16 * 16 * 3, dtype=np.uint8).reshape(16, 16, 3))
    return p


@pytest.fixture
def stub_factory(mp4):
    made = []

    def make(**kw):
        made.append(Stub(mp4, **kw))
        return made[-1]

    yield make
    for s in made:
        s.close()


class Clock:
    """Simulated time: sleep() advances it, so polling and timeouts are tested without waiting."""

    def __init__(self):
        self.t, self.sleeps = 0.0, []

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += s

    def __call__(self):
        return self.t


def _run(stub, image, out, poll=PollPolicy(first_s=2.0, factor=2.0, max_s=5.0, timeout_s=60.0), **kw):
    clock, msgs = Clock(), []
    path = generate_video(image, "the robot walks to the red box", out, VeoOptions(**kw), poll, api_key=KEY,
                          base_url=stub.url, progress=msgs.append, sleep=clock.sleep, clock=clock)
    return path, clock, msgs


def test_request_poll_and_download(stub_factory, image, tmp_path, mp4, caplog):
    caplog.set_level(logging.DEBUG)
    stub = stub_factory(running=4)
    out, clock, msgs = _run(stub, image, tmp_path / "o" / "video.mp4", aspect_ratio="16:9", duration_s=8)
    assert out.read_bytes() == mp4
    frames, fps = read_frames(out)
    assert frames.shape == (4, 32, 48, 3) and fps == 8

    method, path, headers, body = stub.requests[0]
    assert (method, path) == ("POST", "/v1beta/models/veo-3.1-generate-preview:predictLongRunning")
    req = json.loads(body)
    inst = req["instances"][0]
    assert inst["prompt"] == "the robot walks to the red box"
    assert base64.b64decode(inst["image"]["bytesBase64Encoded"]) == image.read_bytes()
    assert inst["image"]["mimeType"] == "image/png"
    assert req["parameters"] == {"sampleCount": 1, "aspectRatio": "16:9", "durationSeconds": 8}
    polls = [r for r in stub.requests if r[1] == f"/v1beta/{OP}"]
    assert len(polls) == 4 and stub.requests[-1][1] == "/v1beta/files/vid1:download?alt=media"
    assert clock.sleeps == [2.0, 4.0, 5.0, 5.0]  # exponential back-off, capped
    for _, p, h, _ in stub.requests:
        assert h.get("x-goog-api-key") == KEY and KEY not in p  # in the header, never in the URL
    assert all(KEY not in m for m in msgs) and KEY not in caplog.text


def test_timeout_names_the_operation(stub_factory, image, tmp_path):
    stub = stub_factory(running=10**6)
    with pytest.raises(VideoSourceError, match=rf"Veo operation {OP} not done after 20 s \(--timeout 20\)") as e:
        _run(stub, image, tmp_path / "v.mp4", poll=PollPolicy(first_s=2.0, factor=2.0, max_s=5.0, timeout_s=20.0))
    polls = [r for r in stub.requests if r[1] == f"/v1beta/{OP}"]
    assert len(polls) == 5  # waits 2 + 4 + 5 + 5 + 4 (the last one shortened to the deadline) = 20 s
    assert not (tmp_path / "v.mp4").exists() and KEY not in str(e.value)


def test_transient_poll_errors_are_retried(stub_factory, image, tmp_path, mp4):
    stub = stub_factory(running=2, flaky_polls=2)
    out, _, msgs = _run(stub, image, tmp_path / "v.mp4")
    assert out.read_bytes() == mp4 and sum("HTTP 503, retrying" in m for m in msgs) == 2


@pytest.mark.parametrize("final, match", [
    ({"error": {"code": 3, "message": "The prompt could not be processed."}},
     rf"Veo operation {OP} failed: The prompt could not be processed\."),
    ({"response": {"generateVideoResponse": {"raiMediaFilteredReasons": ["The image shows a minor."]}}},
     rf"Veo operation {OP} returned no video \(filtered: The image shows a minor\.\)"),
])
def test_failed_operations_say_why(stub_factory, image, tmp_path, final, match):
    with pytest.raises(VideoSourceError, match=match):
        _run(stub_factory(running=1, final=final), image, tmp_path / "v.mp4")


def test_http_errors_are_one_line_without_the_key(stub_factory, image, tmp_path):
    with pytest.raises(VideoSourceError, match=r"^Veo request failed: HTTP 400 Bad Request Image is not supported") as e:
        _run(stub_factory(post_status=400), image, tmp_path / "v.mp4")
    assert KEY not in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(VideoSourceError, match=r"Veo request failed: ConnectionError"):
        generate_video(image, "walk", tmp_path / "v.mp4", api_key=KEY, base_url="http://127.0.0.1:9",
                       poll=PollPolicy(request_timeout_s=2.0), progress=lambda m: None)


def test_the_key_is_not_sent_to_another_host_on_redirect(stub_factory, image, tmp_path, mp4):
    blob = stub_factory()
    stub = stub_factory(running=1, redirect_to=f"{blob.url}/blob/vid1.mp4")
    out, _, _ = _run(stub, image, tmp_path / "v.mp4")
    assert out.read_bytes() == mp4
    (_, path, headers, _), = blob.requests
    assert path == "/blob/vid1.mp4" and "x-goog-api-key" not in {k.lower() for k in headers}


def test_bad_inputs_and_a_missing_key(image, tmp_path):
    with pytest.raises(VideoSourceError, match="set GEMINI_API_KEY or GOOGLE_API_KEY"):
        api_key_from_env({})
    assert api_key_from_env({"GOOGLE_API_KEY": " k2 "}) == "k2"
    assert api_key_from_env({"GEMINI_API_KEY": "k1", "GOOGLE_API_KEY": "k2"}) == "k1"
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(VideoSourceError, match=r"--image .*a\.txt: expected a PNG, JPEG or WebP"):
        generate_video(tmp_path / "a.txt", "walk", tmp_path / "v.mp4", api_key=KEY)
    with pytest.raises(VideoSourceError, match=r"--image .*none\.png: no such file"):
        generate_video(tmp_path / "none.png", "walk", tmp_path / "v.mp4", api_key=KEY)
    with pytest.raises(VideoSourceError, match="--prompt: the instruction is empty"):
        generate_video(image, "  ", tmp_path / "v.mp4", api_key=KEY)


def _cli(*args, env):
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", "generate-video", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120, env=env)


def test_cli_generate_video(stub_factory, image, tmp_path, mp4):
    stub = stub_factory(running=0)  # done at once: the CLI's real 10 s first poll is never waited for
    env = {k: v for k, v in os.environ.items() if k not in ("GEMINI_API_KEY", "GOOGLE_API_KEY")}
    out = tmp_path / "video.mp4"
    args = ("--image", str(image), "--prompt", "walk forward", "--out", str(out), "--timeout", "30",
            "--base-url", stub.url)
    p = _cli(*args, env=env)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "gvhc: error: video generation needs a Gemini API key: set GEMINI_API_KEY or GOOGLE_API_KEY"]
    p = _cli(*args, env={**env, "GEMINI_API_KEY": KEY})
    assert p.returncode == 0, p.stderr
    assert out.read_bytes() == mp4 and f"wrote {out}" in p.stdout
    assert KEY not in p.stdout + p.stderr
    assert stub.requests[0][2]["x-goog-api-key"] == KEY
