"""Test doubles for the editor/critic tests: synthetic sim-like scenes and a local HTTP server.

``scene()`` draws what the sim cell's overhead camera shows at 96x96: a grey-brown floor, a brown
table, a pink mat with a shading gradient, a few coloured blocks on it and a dark arm from the top;
it returns the image and the (x, y) keypoint on the target block. ``FakeServer`` is an
``http.server`` on 127.0.0.1 in a thread that replays scripted responses and records requests.
"""
from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

import numpy as np

BLOCK_COLORS = [(200, 40, 40), (40, 160, 60), (40, 70, 200), (230, 200, 40), (150, 60, 170)]


def scene(size: int = 96, seed: int = 0, n_objects: int = 4, mat_color=(225, 140, 185),
          arm: bool = True) -> tuple[np.ndarray, tuple[float, float]]:
    """(H, W, 3) uint8 synthetic overhead view and the target keypoint (x, y) in its pixels."""
    rng = np.random.default_rng(seed)
    s = size / 96.0
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    img = np.empty((size, size, 3), np.float32)
    img[:] = np.array([110, 100, 90], np.float32)  # floor
    img += (yy / size * 20)[..., None]
    t0, t1 = int(6 * s), int(92 * s)
    img[t0:t1, t0:t1] = np.array([140, 105, 70], np.float32)  # table
    m0x, m0y, m1x, m1y = int(14 * s), int(28 * s), int(84 * s), int(86 * s)
    shade = 0.8 + 0.25 * (xx - m0x) / max(1, m1x - m0x)  # lit from the right
    mat = np.array(mat_color, np.float32) * shade[..., None]
    img[m0y:m1y, m0x:m1x] = mat[m0y:m1y, m0x:m1x]
    centers = []
    while len(centers) < n_objects:
        c = (rng.uniform(m0x + 8 * s, m1x - 8 * s), rng.uniform(m0y + 8 * s, m1y - 8 * s))
        if all(np.hypot(c[0] - d[0], c[1] - d[1]) > 16 * s for d in centers):
            centers.append(c)
    for i, (cx, cy) in enumerate(centers):
        r = 4.5 * s
        block = (np.abs(xx - cx) <= r) & (np.abs(yy - cy) <= r)
        img[block] = np.array(BLOCK_COLORS[i % len(BLOCK_COLORS)], np.float32) * (0.9 + 0.1 * (yy[block] - cy + r) / (2 * r))[:, None]
    if arm:
        arm_mask = (np.abs(xx - (size * 0.6 + (yy * 0.2))) < 4 * s) & (yy < 22 * s)
        img[arm_mask] = (70, 72, 78)
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), (float(centers[0][0]), float(centers[0][1]))


Reply = tuple[int, dict[str, str], bytes] | Callable[[dict[str, Any]], tuple[int, dict[str, str], bytes]]


class FakeServer:
    """Serve scripted replies in order (the last one repeats); ``delay`` seconds before each reply.

    ``requests`` records every request as it arrives; ``replied`` those whose reply was written
    (in reply order); ``peak`` the most requests in flight at once (arrived, not yet replied).
    """

    def __init__(self, replies: list[Reply], delay: float = 0.0) -> None:
        self.replies = list(replies)
        self.delay = delay
        self.requests: list[dict[str, Any]] = []
        self.replied: list[dict[str, Any]] = []
        self.in_flight = self.peak = 0
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            disable_nagle_algorithm = True  # headers and body go out at once, not 40 ms apart (delayed ACK)

            def _serve(self) -> None:
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(length) if length else b""
                req = {"method": self.command, "path": self.path, "headers": dict(self.headers), "body": body}
                with outer.lock:
                    outer.requests.append(req)
                    outer.in_flight += 1
                    outer.peak = max(outer.peak, outer.in_flight)
                    reply = outer.replies[min(len(outer.requests), len(outer.replies)) - 1]
                try:
                    if callable(reply):
                        reply = reply(req)
                    status, headers, payload = reply
                    if outer.delay:
                        time.sleep(outer.delay)
                    try:
                        self.send_response(status)
                        for k, v in headers.items():
                            self.send_header(k, v)
                        self.send_header("Content-Length", str(len(payload)))
                        self.end_headers()
                        self.wfile.write(payload)
                        self.wfile.flush()
                        with outer.lock:
                            outer.replied.append(req)
                    except (BrokenPipeError, ConnectionResetError):
                        pass  # the client timed out and left
                finally:
                    with outer.lock:
                        outer.in_flight -= 1

            do_POST = _serve
            do_GET = _serve

            def log_message(self, *args: Any) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def __enter__(self) -> "FakeServer":
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def json_reply(obj: Any, status: int = 200) -> tuple[int, dict[str, str], bytes]:
    return status, {"Content-Type": "application/json"}, json.dumps(obj).encode()


def png_b64(color: tuple[int, int, int], size: int = 16) -> str:
    """A flat ``color`` PNG of ``size`` x ``size``, base64 (an image a fake API returns)."""
    import base64
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (size, size), tuple(int(c) for c in color)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def gemini_api(req: dict[str, Any]) -> tuple[int, dict[str, str], bytes]:
    """A deterministic Gemini ``generateContent``: an edit (a request with a ``seed``) returns a flat
    image whose colour is a function of the seed; a critique (no seed) a verdict that is a function
    of the request's bytes (its images), so that a rerun gets the same answer for the same request."""
    import hashlib

    body = json.loads(req["body"])
    seed = (body.get("generationConfig") or {}).get("seed")
    if seed is not None:
        colour = ((seed * 37) % 256, (seed * 91) % 256, (seed * 53) % 256)
        return json_reply({"candidates": [{"content": {"parts": [
            {"inlineData": {"mimeType": "image/png", "data": png_b64(colour)}}]}}]})
    parts = body["contents"][0]["parts"]
    n = sum(1 for p in parts if "inline_data" in p) - 1  # the original, then the candidates
    h = int(hashlib.sha256(req["body"]).hexdigest(), 16)
    text = f"Image {h % n} shows the change.\nAnswer: True, index {h % n}" if h % 4 else "None does.\nAnswer: False"
    return json_reply({"candidates": [{"content": {"parts": [{"text": text}], "role": "model"}}]})
