import base64
import io
import json
import os
import stat
import time

import numpy as np
import pytest
from PIL import Image
from relations_helpers import LocalServer

from dsg_env.relations.llm_client import (
    ChatClient,
    InsecureKeyWarning,
    LLMConfig,
    LLMError,
    LLMUnavailable,
    image_data_url,
    image_part,
    text_part,
)


def _client(server, tmp_path, sleeps=None, **kw):
    cfg = dict(base_url=server.base_url, model="test-vlm", api_key="sk-test", timeout_s=0.5, max_retries=3,
               backoff_s=0.01, cache_dir=str(tmp_path / "cache"))
    cfg.update(kw)
    return ChatClient(LLMConfig(**cfg), sleep=(sleeps.append if sleeps is not None else lambda s: None))


MSG = [{"role": "user", "content": "Say hello."}]


def test_request_format_and_answer(chat_server, tmp_path):
    c = _client(chat_server, tmp_path)
    r = c.chat(MSG)
    assert r.text == "hello" and not r.cached and r.attempts == 1
    (req,) = chat_server.requests
    assert chat_server.paths == ["/v1/chat/completions"]
    assert req["model"] == "test-vlm" and req["messages"] == MSG and req["temperature"] == 0.0
    assert chat_server.headers[0]["Authorization"] == "Bearer sk-test"
    assert r.usage == {"prompt_tokens": 1, "completion_tokens": 1}


def test_cache_makes_a_rerun_free(chat_server, tmp_path):
    c = _client(chat_server, tmp_path)
    c.chat(MSG)
    again = _client(chat_server, tmp_path)  # a new process would read the same folder
    r = again.chat(MSG)
    assert r.cached and r.text == "hello" and r.attempts == 0
    assert len(chat_server.requests) == 1 and again.requests_sent == 0 and again.cache_hits == 1
    files = list((tmp_path / "cache").rglob("*"))
    assert [f.name for f in files if f.is_file()] == [f"{r.key}.json"]  # no temporary file left behind
    # Another model or other messages miss the cache.
    _client(chat_server, tmp_path, model="other").chat(MSG)
    c.chat([{"role": "user", "content": "Say hi."}])
    assert len(chat_server.requests) == 3
    # Disabled cache: always sent.
    _client(chat_server, tmp_path, cache_dir="").chat(MSG)
    assert len(chat_server.requests) == 4


def test_atomic_writers_respect_umask_llm_cache(chat_server, tmp_path):
    """A cache entry is 0o666 & ~umask like any file (mkstemp made it 0600), and no temp file stays."""
    old = os.umask(0o027)
    try:
        r = _client(chat_server, tmp_path).chat(MSG)
    finally:
        os.umask(old)
    (f,) = [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert f.name == f"{r.key}.json" and stat.S_IMODE(f.stat().st_mode) == 0o640
    assert _client(chat_server, tmp_path).chat(MSG).cached


def test_retries_5xx_and_429_with_exponential_backoff(chat_server, tmp_path):
    script = [(500, "boom"), (503, "busy"), (429, "slow down"), (200, "finally")]
    chat_server.responder = lambda req, h: script.pop(0)
    sleeps = []
    c = _client(chat_server, tmp_path, sleeps)
    r = c.chat(MSG)
    assert r.text == "finally" and r.attempts == 4 and c.retries == 3
    assert sleeps == pytest.approx([0.01, 0.02, 0.04])


def test_gives_up_after_max_retries(chat_server, tmp_path):
    chat_server.responder = lambda req, h: (500, "down")
    c = _client(chat_server, tmp_path, max_retries=2)
    with pytest.raises(LLMError, match="after 3 attempts.*HTTP 500") as e:
        c.chat(MSG)
    assert e.value.status == 500 and len(chat_server.requests) == 3
    # Nothing was cached: a later call asks again.
    chat_server.responder = lambda req, h: (200, "back")
    assert c.chat(MSG).text == "back"


def test_client_errors_are_not_retried(chat_server, tmp_path):
    chat_server.responder = lambda req, h: (401, "bad key")
    with pytest.raises(LLMError, match="HTTP 401") as e:
        _client(chat_server, tmp_path).chat(MSG)
    assert e.value.status == 401 and len(chat_server.requests) == 1


def test_timeout_is_retried(chat_server, tmp_path):
    script = [("sleep", 1.0), (200, "in time")]
    chat_server.responder = lambda req, h: script.pop(0)
    c = _client(chat_server, tmp_path, timeout_s=0.3)
    r = c.chat(MSG)
    assert r.text == "in time" and r.attempts == 2


def test_unreachable_server_fails_clearly(tmp_path):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    c = ChatClient(LLMConfig(base_url=f"http://127.0.0.1:{port}", model="m", max_retries=1, timeout_s=0.5,
                             cache_dir=""), sleep=lambda s: None)
    assert c.endpoint == f"http://127.0.0.1:{port}/v1/chat/completions"
    with pytest.raises(LLMError, match="cannot reach"):
        c.chat(MSG)
    assert c.requests_sent == 2


def test_config_from_environment(monkeypatch):
    for k in ("DSG_LLM_BASE_URL", "DSG_LLM_MODEL", "DSG_LLM_API_KEY", "OPENAI_API_KEY"):
        monkeypatch.delenv(k, raising=False)
    with pytest.raises(ValueError, match="DSG_LLM_BASE_URL"):
        LLMConfig().resolved()
    monkeypatch.setenv("DSG_LLM_BASE_URL", "http://127.0.0.1:9/v1/")
    with pytest.raises(ValueError, match="DSG_LLM_MODEL"):
        LLMConfig().resolved()
    monkeypatch.setenv("DSG_LLM_MODEL", "qwen3-vl-plus")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-openai")
    cfg = LLMConfig().resolved()
    assert (cfg.base_url, cfg.model, cfg.api_key) == ("http://127.0.0.1:9/v1", "qwen3-vl-plus", "sk-openai")
    monkeypatch.setenv("DSG_LLM_API_KEY", "sk-dsg")
    assert LLMConfig().resolved().api_key == "sk-dsg"
    assert LLMConfig(model="explicit").resolved().model == "explicit"
    with pytest.raises(ValueError, match="http"):
        LLMConfig(base_url="ftp://x").resolved()


def test_image_parts_are_png_data_urls():
    rgb = np.random.default_rng(0).integers(0, 255, (12, 9, 3), dtype=np.uint8)
    url = image_data_url(rgb)
    assert url.startswith("data:image/png;base64,")
    back = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    np.testing.assert_array_equal(back, rgb)
    assert image_part(rgb)["type"] == "image_url" and text_part("x") == {"type": "text", "text": "x"}
    assert image_data_url(rgb, "JPEG").startswith("data:image/jpeg;base64,")
    with pytest.raises(ValueError, match="uint8"):
        image_data_url(rgb.astype(np.float32))


def test_response_without_text_is_an_error(chat_server, tmp_path):
    chat_server.responder = lambda req, h: (200, None)  # "content": null
    with pytest.raises(LLMError, match="not text"):
        _client(chat_server, tmp_path).chat(MSG)
    assert len(chat_server.requests) == 1  # a well-formed HTTP answer is not retried


class _Redirector(LocalServer):
    """A server on 127.0.0.1 that answers every POST with a redirect to ``target`` (a path or a URL)."""

    def __init__(self, code: int, target: str):
        from http.server import BaseHTTPRequestHandler

        outer = self
        self.code, self.target, self.hits = code, target, 0

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                outer.hits += 1
                self.send_response(outer.code)
                self.send_header("Location", outer.target)
                self.send_header("Content-Length", "0")
                self.end_headers()

        self.serve(Handler)


@pytest.mark.parametrize("code", [301, 302, 303, 307, 308])
def test_llm_key_not_sent_on_cross_origin_redirect(chat_server, tmp_path, code):
    # Two servers on two ports are two origins: the redirect to the other one must not be followed.
    other = chat_server.base_url.replace("/v1", "/v1/chat/completions")
    redirector = _Redirector(code, other)
    try:
        c = ChatClient(LLMConfig(base_url=redirector.base_url, model="m", api_key="sk-secret", max_retries=2,
                                 timeout_s=2.0, cache_dir=""), sleep=lambda s: None)
        with pytest.raises(LLMError, match="refusing to follow HTTP .* another origin") as e:
            c.chat(MSG)
        assert e.value.status == code
        assert chat_server.requests == [] and chat_server.headers == []  # the key never reached it
        assert redirector.hits == 1  # not retried
        # A redirect to a URL with credentials in it is refused too, and they are not echoed.
        port = chat_server.base_url.split(":")[2].split("/")[0]
        redirector.target = f"http://user:pw-secret@127.0.0.1:{port}/v1/chat/completions"
        with pytest.raises(LLMError) as e:
            c.chat(MSG)
        assert "pw-secret" not in str(e.value) and chat_server.requests == []
    finally:
        redirector.close()


def test_llm_same_origin_307_redirect_keeps_the_post():
    # A redirect within the origin (here to another path) is followed, with the same POST body.
    seen = []
    from http.server import BaseHTTPRequestHandler

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def do_POST(self):
            body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            seen.append((self.path, self.headers.get("Authorization"), body))
            if self.path == "/v1/chat/completions":
                self.send_response(307)
                self.send_header("Location", "/v2/chat/completions")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            raw = json.dumps({"choices": [{"message": {"content": "moved here"}}]}).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(raw)))
            self.end_headers()
            self.wfile.write(raw)

    srv = LocalServer()
    srv.serve(Handler)
    try:
        c = ChatClient(LLMConfig(base_url=srv.base_url, model="m", api_key="sk-k", cache_dir=""))
        assert c.chat(MSG).text == "moved here"
        assert [p for p, _, _ in seen] == ["/v1/chat/completions", "/v2/chat/completions"]
        assert seen[1][1] == "Bearer sk-k" and seen[1][2] == seen[0][2]
    finally:
        srv.close()


def test_llm_plain_http_key_to_remote_host_warns_once(recwarn):
    from dsg_env.relations import transport

    transport._WARNED_PLAINTEXT.discard("10.255.255.1")
    # No request is sent: the warning comes when the client is made.
    ChatClient(LLMConfig(base_url="http://127.0.0.1:9/v1", model="m", api_key="sk", cache_dir=""))
    ChatClient(LLMConfig(base_url="http://localhost:9/v1", model="m", api_key="sk", cache_dir=""))
    ChatClient(LLMConfig(base_url="https://10.255.255.1:9/v1", model="m", api_key="sk", cache_dir=""))
    ChatClient(LLMConfig(base_url="http://10.255.255.1:9/v1", model="m", cache_dir=""))  # no key
    assert not [w for w in recwarn if issubclass(w.category, InsecureKeyWarning)]
    with pytest.warns(InsecureKeyWarning, match="unencrypted.*10.255.255.1"):
        ChatClient(LLMConfig(base_url="http://10.255.255.1:9/v1", model="m", api_key="sk", cache_dir=""))
    recwarn.clear()
    ChatClient(LLMConfig(base_url="http://10.255.255.1:9/v1", model="m", api_key="sk", cache_dir=""))
    assert not [w for w in recwarn if issubclass(w.category, InsecureKeyWarning)]  # once


def test_llm_url_userinfo_never_echoed():
    for url in ("http://user:pw-secret@127.0.0.1:9/v1", "ftp://user:pw-secret@127.0.0.1:9/v1"):
        with pytest.raises(ValueError) as e:
            LLMConfig(base_url=url, model="m").resolved()
        assert "pw-secret" not in str(e.value) and "***@127.0.0.1:9" in str(e.value)


class _RawServer(LocalServer):
    """A server on 127.0.0.1 whose handler ``serve(wfile)`` writes the raw HTTP response bytes."""

    def __init__(self, serve):
        from http.server import BaseHTTPRequestHandler

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                try:
                    serve(self.wfile)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.serve(Handler)


def _trickle(data: bytes, every: float = 0.5):
    def serve(wfile):
        for i in range(len(data)):
            wfile.write(data[i:i + 1])
            wfile.flush()
            time.sleep(every)
    return serve


_ANSWER = json.dumps({"choices": [{"message": {"content": "slow"}}]}).encode()


@pytest.mark.parametrize("part", ["body", "headers"])
def test_llm_total_deadline_cuts_a_trickling_server(tmp_path, part):
    # One byte per 0.5 s never trips a per-read timeout; the 1 s deadline of the attempt must.
    head = b"HTTP/1.1 200 OK\r\nContent-Length: %d\r\n\r\n" % len(_ANSWER)
    if part == "body":
        def serve(wfile):
            wfile.write(head)
            _trickle(_ANSWER)(wfile)
    else:
        serve = _trickle(head + _ANSWER)
    srv = _RawServer(serve)
    try:
        c = ChatClient(LLMConfig(base_url=srv.base_url, model="m", timeout_s=1.0, max_retries=0, cache_dir=""))
        t0 = time.perf_counter()
        with pytest.raises(LLMError, match="timeout.*deadline"):
            c.chat(MSG)
        assert time.perf_counter() - t0 < 1.8
    finally:
        srv.close()


@pytest.mark.parametrize("with_length", [True, False])
def test_llm_response_size_is_capped(tmp_path, with_length):
    big = json.dumps({"choices": [{"message": {"content": "x" * 300_000}}]}).encode()

    def serve(wfile):
        wfile.write(b"HTTP/1.1 200 OK\r\n" + (b"Content-Length: %d\r\n" % len(big) if with_length else b"")
                    + b"Connection: close\r\n\r\n" + big)

    srv = _RawServer(serve)
    try:
        c = ChatClient(LLMConfig(base_url=srv.base_url, model="m", timeout_s=5.0, max_retries=3,
                                 max_response_bytes=100_000, cache_dir=""), sleep=lambda s: None)
        with pytest.raises(LLMError, match="exceeds max_response_bytes=100000"):
            c.chat(MSG)
        assert c.requests_sent == 1  # not retried
        ok = ChatClient(LLMConfig(base_url=srv.base_url, model="m", timeout_s=5.0, cache_dir=""))
        assert len(ok.chat(MSG).text) == 300_000  # the default cap (8 MiB) lets it through
    finally:
        srv.close()


def test_llm_circuit_breaker_after_repeated_failures(chat_server, tmp_path):
    chat_server.responder = lambda req, h: (503, "down")
    sleeps = []
    c = _client(chat_server, tmp_path, sleeps, max_retries=5, breaker_threshold=3, breaker_cooldown_s=0.3)
    with pytest.raises(LLMUnavailable, match="failed 3 times in a row"):
        c.chat(MSG)
    assert len(chat_server.requests) == 3 and len(sleeps) == 2  # stopped retrying at the threshold
    t0 = time.perf_counter()
    with pytest.raises(LLMUnavailable, match="circuit open"):
        c.chat([{"role": "user", "content": "another question"}])
    assert len(chat_server.requests) == 3 and time.perf_counter() - t0 < 0.1  # no request sent
    time.sleep(0.35)  # after the cooldown one attempt goes through; an answer closes the breaker
    chat_server.responder = lambda req, h: (200, "back")
    assert c.chat(MSG).text == "back" and c.consecutive_failures == 0
    # A dead endpoint: every pair after the first costs nothing.
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    dead = ChatClient(LLMConfig(base_url=f"http://127.0.0.1:{port}", model="m", max_retries=4, cache_dir=""),
                      sleep=lambda s: None)
    with pytest.raises(LLMUnavailable):
        dead.chat(MSG)
    assert dead.requests_sent == 5  # the default threshold is one call's attempts
    for _ in range(3):
        with pytest.raises(LLMUnavailable):
            dead.chat(MSG)
    assert dead.requests_sent == 5
