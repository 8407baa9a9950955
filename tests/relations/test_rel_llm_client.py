import base64
import io
import os
import stat

import numpy as np
import pytest
from PIL import Image

from dsg_env.relations.llm_client import (
    ChatClient,
    LLMConfig,
    LLMError,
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
