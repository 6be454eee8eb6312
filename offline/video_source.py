"""Video source: a file, or a video generated from one image and an instruction by Veo 3.1 through the
Gemini API.

Why plain REST (``requests``) and not Google's ``google-genai`` client: from google-genai 3.0 on (3.9.0 is
current), ``models.generate_videos`` raises "only supported in Gemini Enterprise Agent Platform mode" for
an API-key (Gemini Developer API) client; only its Vertex AI mode still generates videos. So the three
documented calls of the Gemini API's Veo REST interface are made here, with the same JSON the client
used to send (google-genai 2.34.0's Gemini-API converters):

  POST {base}/v1beta/models/{model}:predictLongRunning      -> {"name": "models/.../operations/ID"}
       {"instances": [{"prompt": P, "image": {"bytesBase64Encoded": B64, "mimeType": M}}],
        "parameters": {"sampleCount": 1, "aspectRatio", "resolution", "durationSeconds", "negativePrompt"}}
  GET  {base}/v1beta/{operation name}                        -> {"done": bool, "error"?, "response"?:
       {"generateVideoResponse": {"generatedSamples": [{"video": {"uri": U}}], "raiMediaFilteredReasons"?}}}
  GET  U (redirects followed; the key is sent to the API's host only) -> the MP4 bytes

The key travels only in the ``x-goog-api-key`` header, and only to the API's own host. It comes from
GEMINI_API_KEY or GOOGLE_API_KEY (or the caller) and is never printed, logged or written: messages are
built here from status codes and the API's error text, with the key scrubbed should any text ever echo
it. Polling backs off exponentially to a cap and gives up after a timeout; 429 and 5xx answers to a poll
are retried until then.
"""

from __future__ import annotations

import base64
import mimetypes
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable
from urllib.parse import urljoin, urlsplit

from gvhc.runtime.errors import GvhcError

DEFAULT_MODEL = "veo-3.1-generate-preview"
DEFAULT_BASE_URL = "https://generativelanguage.googleapis.com"
KEY_VARIABLES = ("GEMINI_API_KEY", "GOOGLE_API_KEY")


class VideoSourceError(GvhcError, RuntimeError):
    """The video could not be generated or fetched: says which step failed and why."""


@dataclass(frozen=True, slots=True)
class PollPolicy:
    """First wait, growth factor and cap of the polling interval [s]; overall timeout [s]; per-request timeout [s]."""

    first_s: float = 10.0
    factor: float = 1.5
    max_s: float = 30.0
    timeout_s: float = 900.0
    request_timeout_s: float = 60.0

    def delays(self):
        d = self.first_s
        while True:
            yield d
            d = min(d * self.factor, self.max_s)


@dataclass(frozen=True, slots=True)
class VeoOptions:
    model: str = DEFAULT_MODEL
    aspect_ratio: str | None = None   # "16:9" or "9:16"; the API's default when None
    resolution: str | None = None     # "720p", "1080p"
    duration_s: int | None = None     # 4, 6 or 8 for Veo 3.1
    negative_prompt: str | None = None


def api_key_from_env(env: dict[str, str] | None = None) -> str:
    env = dict(os.environ) if env is None else env
    for k in KEY_VARIABLES:
        if env.get(k, "").strip():
            return env[k].strip()
    raise VideoSourceError("video generation needs a Gemini API key: set GEMINI_API_KEY or GOOGLE_API_KEY")


def request_body(prompt: str, image_bytes: bytes, mime: str, opts: VeoOptions) -> dict:
    params = {"sampleCount": 1, "aspectRatio": opts.aspect_ratio, "resolution": opts.resolution,
              "durationSeconds": opts.duration_s, "negativePrompt": opts.negative_prompt}
    return {"instances": [{"prompt": prompt, "image": {"bytesBase64Encoded": base64.b64encode(image_bytes).decode(),
                                                       "mimeType": mime}}],
            "parameters": {k: v for k, v in params.items() if v is not None}}


class _Api:
    """The three calls, with one place that turns a failure into a one-line error without the key."""

    def __init__(self, key: str, base_url: str, timeout_s: float):
        import requests

        self.requests, self.key, self.base, self.timeout = requests, key, base_url.rstrip("/"), timeout_s
        self.session = requests.Session()
        self.session.headers["x-goog-api-key"] = key

    def _scrub(self, text: str) -> str:
        return " ".join(text.split()).replace(self.key, "***") if self.key else " ".join(text.split())

    def _error(self, step: str, r=None, exc: Exception | None = None) -> VideoSourceError:
        if exc is not None:
            return VideoSourceError(self._scrub(f"Veo {step} failed: {type(exc).__name__}: {exc}"))
        try:
            msg = r.json().get("error", {}).get("message", "")
        except ValueError:
            msg = r.text[:200]
        return VideoSourceError(self._scrub(f"Veo {step} failed: HTTP {r.status_code} {r.reason or ''} {msg}"))

    def call(self, step: str, method: str, url: str, **kw):
        try:
            r = self.session.request(method, url, timeout=self.timeout, **kw)
        except self.requests.RequestException as e:
            raise self._error(step, exc=e) from None
        return r

    def same_host(self, url: str) -> bool:
        a, b = urlsplit(url), urlsplit(self.base)
        return (a.scheme, a.netloc) == (b.scheme, b.netloc)


def _operation_video_uri(op: dict, name: str) -> str:
    if op.get("error"):
        raise VideoSourceError(f"Veo operation {name} failed: {op['error'].get('message', op['error'])}")
    res = (op.get("response") or {}).get("generateVideoResponse") or {}
    samples = res.get("generatedSamples") or []
    uri = ((samples[0] if samples else {}).get("video") or {}).get("uri")
    if not uri:
        why = res.get("raiMediaFilteredReasons")
        raise VideoSourceError(f"Veo operation {name} returned no video" + (f" (filtered: {'; '.join(why)})" if why else ""))
    return uri


def _download(api: _Api, uri: str, max_redirects: int = 5):
    """GET the video, following redirects by hand: requests would forward the key header to any host."""
    for _ in range(max_redirects + 1):
        r = api.call("download", "GET", uri, allow_redirects=False,
                     headers=None if api.same_host(uri) else {"x-goog-api-key": None})
        if not r.is_redirect:
            return r
        uri = urljoin(uri, r.headers["location"])
    raise VideoSourceError(f"Veo download failed: more than {max_redirects} redirects")


def generate_video(image: Path, prompt: str, out: Path, opts: VeoOptions = VeoOptions(),
                   poll: PollPolicy = PollPolicy(), api_key: str | None = None, base_url: str = DEFAULT_BASE_URL,
                   progress: Callable[[str], None] = print, sleep: Callable[[float], None] = time.sleep,
                   clock: Callable[[], float] = time.monotonic) -> Path:
    """Image + instruction -> `out` (MP4). base_url points the calls at another endpoint (a proxy, a test
    server); the default is the Gemini API."""
    image = Path(image)
    if not image.is_file():
        raise VideoSourceError(f"--image {image}: no such file")
    mime = mimetypes.guess_type(image.name)[0]
    if mime not in ("image/png", "image/jpeg", "image/webp"):
        raise VideoSourceError(f"--image {image}: expected a PNG, JPEG or WebP image, got {mime or 'an unknown type'}")
    if not prompt.strip():
        raise VideoSourceError("--prompt: the instruction is empty")
    api = _Api(api_key if api_key is not None else api_key_from_env(), base_url, poll.request_timeout_s)

    progress(f"generate-video: asking {opts.model} for a video from {image.name}")
    r = api.call("request", "POST", f"{api.base}/v1beta/models/{opts.model}:predictLongRunning",
                 json=request_body(prompt, image.read_bytes(), mime, opts))
    if r.status_code != 200:
        raise api._error("request", r)
    op = r.json()
    name = op.get("name")
    if not name:
        raise VideoSourceError("Veo request failed: the answer names no operation")
    t0, delays = clock(), poll.delays()
    while not op.get("done"):
        waited = clock() - t0
        if waited >= poll.timeout_s:
            raise VideoSourceError(f"Veo operation {name} not done after {waited:.0f} s (--timeout {poll.timeout_s:g}); "
                                   "it may still finish on the server")
        sleep(min(next(delays), poll.timeout_s - waited))
        r = api.call(f"poll of {name}", "GET", f"{api.base}/v1beta/{name}")
        if r.status_code == 429 or r.status_code >= 500:  # transient: keep polling until the timeout
            progress(f"generate-video: {name}: HTTP {r.status_code}, retrying")
            continue
        if r.status_code != 200:
            raise api._error(f"poll of {name}", r)
        op = r.json()
        progress(f"generate-video: {name}: {'done' if op.get('done') else 'running'} after {clock() - t0:.0f} s")
    uri = _operation_video_uri(op, name)
    r = _download(api, uri)
    if r.status_code != 200:
        raise api._error("download", r)
    if not r.content:
        raise VideoSourceError(f"Veo operation {name}: the downloaded video is empty")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(r.content)
    progress(f"generate-video: wrote {out} ({len(r.content)} bytes)")
    return out
