"""Helpers of the relation tests: constructed tabletop scenes and a local OpenAI-compatible server."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from dsg_env.relations.objects import RelationObject
from dsg_env.relations.synthetic import box_surface_points, open_box_points, table_points

TABLE_TOP = 0.75

IDS = {
    "table": "DiningTable|+0.00|+0.00|+0.38",
    "mug": "Mug|+0.20|+0.10|+0.80",
    "bowl": "Bowl|-0.30|-0.10|+0.78",
    "apple": "Apple|-0.30|-0.10|+0.79",
    "book": "Book|+0.30|-0.25|+0.77",
    "lamp": "DeskLamp|+0.51|-0.25|+0.95",
    "fridge": "Fridge|+4.00|+3.00|+0.90",
}


def tabletop_objects(seed: int = 0) -> dict[str, RelationObject]:
    """A table with a mug on it, an apple in a bowl, a book next to a lamp, and a far-away fridge."""
    rng = np.random.default_rng(seed)
    t = TABLE_TOP
    pts = {
        "table": table_points((0.0, 0.0), (1.2, 0.8, t), 3000, rng),
        "mug": box_surface_points((0.2, 0.1, t + 0.05), (0.08, 0.08, 0.10), 400, rng),
        "bowl": open_box_points((-0.3, -0.1, t + 0.03), (0.18, 0.18, 0.06), 500, rng),
        "apple": box_surface_points((-0.3, -0.1, t + 0.005 + 0.035), (0.07, 0.07, 0.07), 300, rng),
        "book": box_surface_points((0.3, -0.25, t + 0.015), (0.2, 0.15, 0.03), 400, rng),
        "lamp": box_surface_points((0.3 + 0.1 + 0.03 + 0.075, -0.25, t + 0.2), (0.15, 0.15, 0.4), 500, rng),
        "fridge": box_surface_points((4.0, 3.0, 0.9), (0.8, 0.7, 1.8), 600, rng),
    }
    labels = {k: IDS[k].split("|")[0] for k in IDS}
    return {k: RelationObject.from_points(IDS[k], labels[k], p) for k, p in pts.items()}



class LocalServer:
    """An HTTP server on 127.0.0.1 in a daemon thread (network tests never leave the machine)."""

    def serve(self, handler) -> None:

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.httpd.daemon_threads = True
        self.httpd.block_on_close = False
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self.thread.start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


class FakeChatServer(LocalServer):
    """A /v1/chat/completions server on 127.0.0.1 whose answers come from ``responder``.

    ``responder(request_json, headers) -> (status, content)``: status 200 sends ``content`` as the
    assistant message; another status sends it as the error body; ``("sleep", seconds)`` sleeps
    (longer than the client's timeout) and then answers ``"late"``. Every request is recorded.
    """

    def __init__(self):
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.paths: list[str] = []
        self.responder = lambda req, headers: (200, "hello")
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep the test output clean
                pass

            def do_POST(self):
                n = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(n).decode("utf-8"))
                with outer._lock:
                    outer.requests.append(body)
                    outer.headers.append(dict(self.headers))
                    outer.paths.append(self.path)
                status, content = outer.responder(body, dict(self.headers))
                try:
                    if status == "sleep":
                        time.sleep(float(content))
                        status, content = 200, "late"
                    if status == 200:
                        data = {"id": "x", "object": "chat.completion", "model": body.get("model"),
                                "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                                             "finish_reason": "stop"}],
                                "usage": {"prompt_tokens": 1, "completion_tokens": 1}}
                        raw = json.dumps(data).encode()
                    else:
                        raw = json.dumps({"error": {"message": str(content)}}).encode()
                    self.send_response(int(status))
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(raw)))
                    if int(status) == 429:
                        self.send_header("Retry-After", "0")
                    self.end_headers()
                    self.wfile.write(raw)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout)

        self.serve(Handler)


def request_images(req: dict) -> list[str]:
    """The image URLs of a recorded request."""
    out = []
    for m in req["messages"]:
        if isinstance(m["content"], list):
            out += [p["image_url"]["url"] for p in m["content"] if p.get("type") == "image_url"]
    return out


def request_text(req: dict) -> str:
    """All text of a recorded request."""
    parts = []
    for m in req["messages"]:
        c = m["content"]
        parts += [c] if isinstance(c, str) else [p.get("text", "") for p in c if p.get("type") == "text"]
    return "\n".join(parts)
