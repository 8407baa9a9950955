"""A small OpenAI-compatible chat client (``POST {base_url}/chat/completions``) on the standard library.

Works with any server speaking the OpenAI chat API: vLLM, Ollama, DashScope's Qwen3-VL (the paper
uses Qwen3-VL-Plus), OpenAI itself. Nothing is hard-coded: the base URL, model and key come from
:class:`LLMConfig` or the environment (``DSG_LLM_BASE_URL``, ``DSG_LLM_MODEL``, ``DSG_LLM_API_KEY``
or ``OPENAI_API_KEY``). ``base_url`` is the API root that ends in ``/v1`` (``http://host:8000/v1``);
a root without it gets ``/v1`` added.

- Images go as base64 data URLs in ``image_url`` content parts (:func:`image_part`).
- Bounded calls: ``timeout_s`` is the total deadline of one attempt (connect, send, headers and
  body: a server trickling bytes is cut at it, not per read), an answer larger than
  ``max_response_bytes`` is refused, and a circuit breaker stops calling an endpoint after
  ``breaker_threshold`` consecutive failed attempts for ``breaker_cooldown_s``
  (:class:`LLMUnavailable`, no request sent).
- HTTP 5xx, 429 and timeouts / connection errors are retried with exponential backoff
  (``backoff_s * 2**attempt``, capped; a 429's ``Retry-After`` is honoured up to the cap); other
  4xx raise at once.
- An on-disk cache keyed by the SHA-256 of ``(model, messages, generation parameters)``: a rerun
  sends no request. Entries are written atomically (temporary file + rename).
- Credentials stay with the configured origin: a redirect to another scheme, host or port is
  refused (never followed with the ``Authorization`` header), a key sent over plain ``http`` to a
  host that is not the loopback warns once per host, and a base URL carrying ``user:password@`` is
  rejected without echoing it.

The transport (deadline, redirects, the plaintext-key warning) and the errors are in
:mod:`dsg_env.relations.transport`.
"""

from __future__ import annotations

import base64
import hashlib
import http.client
import io
import json
import os
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dsg_env.io import write_json_atomic
from dsg_env.relations.transport import (
    Deadline,
    DeadlineExceeded,
    DeadlineHTTPHandler,
    DeadlineHTTPSHandler,
    InsecureKeyWarning,
    LLMError,
    LLMUnavailable,
    SameOriginRedirects,
    redact,
    warn_plaintext_key,
)

__all__ = ["ChatClient", "ChatResult", "InsecureKeyWarning", "LLMConfig", "LLMError", "LLMUnavailable",
           "image_data_url", "image_part", "text_part"]

ENV_BASE_URL = "DSG_LLM_BASE_URL"
ENV_MODEL = "DSG_LLM_MODEL"
ENV_API_KEY = "DSG_LLM_API_KEY"
ENV_CACHE_DIR = "DSG_LLM_CACHE_DIR"


@dataclass
class LLMConfig:
    """Where and how to call the chat API.

    Attributes:
        base_url: API root (``http://127.0.0.1:8000/v1``); ``None`` = ``$DSG_LLM_BASE_URL``.
        model: model name; ``None`` = ``$DSG_LLM_MODEL``.
        api_key: bearer token; ``None`` = ``$DSG_LLM_API_KEY`` or ``$OPENAI_API_KEY`` (may stay unset
            for local servers).
        timeout_s: total deadline of one attempt (seconds): connecting, sending, the headers and the
            whole body; a server trickling bytes is cut at it.
        max_retries: retries after the first attempt on 5xx / 429 / timeouts / connection errors.
        backoff_s: first backoff delay; doubles each retry.
        backoff_max_s: cap of one delay.
        temperature: sampling temperature (0 = deterministic answers, which the cache assumes).
        max_tokens: answer length cap (``None`` = the server's default).
        cache_dir: on-disk cache folder; ``None`` = ``$DSG_LLM_CACHE_DIR`` or
            ``~/.cache/dsg_env/llm``; ``""`` disables the cache.
        extra_body: extra JSON fields sent with every request (e.g. ``{"top_p": 1}``).
        max_response_bytes: a larger answer is refused (not retried).
        breaker_threshold: after this many consecutive failed attempts (timeouts, connection
            errors, 5xx, 429) the endpoint is not called for ``breaker_cooldown_s``: every call
            raises :class:`LLMUnavailable` at once (cached answers are still served); ``0`` disables.
        breaker_cooldown_s: how long the breaker stays open; then one attempt is let through.
    """

    base_url: str | None = None
    model: str | None = None
    api_key: str | None = None
    timeout_s: float = 60.0
    max_retries: int = 4
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    temperature: float = 0.0
    max_tokens: int | None = 512
    cache_dir: str | None = None
    extra_body: dict = field(default_factory=dict)
    max_response_bytes: int = 8 * 2**20
    breaker_threshold: int = 5
    breaker_cooldown_s: float = 60.0

    def resolved(self) -> LLMConfig:
        """A copy with the environment filled in; raises ``ValueError`` naming what is missing."""
        base = self.base_url or os.environ.get(ENV_BASE_URL)
        model = self.model or os.environ.get(ENV_MODEL)
        key = self.api_key or os.environ.get(ENV_API_KEY) or os.environ.get("OPENAI_API_KEY")
        if not base:
            raise ValueError(f"no LLM base URL: set LLMConfig.base_url or ${ENV_BASE_URL}")
        if not model:
            raise ValueError(f"no LLM model: set LLMConfig.model or ${ENV_MODEL}")
        if not base.startswith(("http://", "https://")):
            raise ValueError(f"LLM base URL must start with http:// or https://, got {redact(base)!r}")
        if "@" in urllib.parse.urlsplit(base).netloc:
            raise ValueError(f"LLM base URL must not carry credentials (user:password@), got {redact(base)!r}; "
                             f"pass the key as LLMConfig.api_key or ${ENV_API_KEY}")
        base = base.rstrip("/")
        if not base.endswith("/v1") and "/v1/" not in base + "/":
            base += "/v1"
        cache = self.cache_dir
        if cache is None:
            cache = os.environ.get(ENV_CACHE_DIR) or str(Path.home() / ".cache" / "dsg_env" / "llm")
        if self.timeout_s <= 0 or self.max_retries < 0 or self.backoff_s < 0:
            raise ValueError("timeout_s must be > 0, max_retries and backoff_s >= 0")
        if self.max_response_bytes < 1 or self.breaker_threshold < 0 or self.breaker_cooldown_s < 0:
            raise ValueError("max_response_bytes must be >= 1, breaker_threshold and breaker_cooldown_s >= 0")
        return replace(self, base_url=base, model=model, api_key=key, cache_dir=cache,
                       extra_body=dict(self.extra_body))


def text_part(text: str) -> dict:
    """A text content part."""
    return {"type": "text", "text": str(text)}


def image_data_url(rgb: np.ndarray, fmt: str = "PNG") -> str:
    """``[H, W, 3]`` uint8 image -> ``data:image/png;base64,...`` (or JPEG with ``fmt="JPEG"``)."""
    from PIL import Image

    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"image must be [H, W, 3] uint8, got {a.shape} {a.dtype}")
    if fmt.upper() not in ("PNG", "JPEG"):
        raise ValueError(f"image format must be PNG or JPEG, got {fmt!r}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a)).save(buf, format=fmt.upper())
    mime = "image/png" if fmt.upper() == "PNG" else "image/jpeg"
    return f"data:{mime};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def image_part(rgb: np.ndarray, fmt: str = "PNG") -> dict:
    """An ``image_url`` content part holding the image as a base64 data URL."""
    return {"type": "image_url", "image_url": {"url": image_data_url(rgb, fmt)}}


@dataclass
class ChatResult:
    """One answer.

    Attributes:
        text: the assistant message content.
        cached: served from the on-disk cache (no request sent).
        attempts: HTTP attempts made (0 when cached).
        latency_s: wall time of this call.
        key: cache key (SHA-256 hex).
        usage: the server's ``usage`` block, when it sent one.
    """

    text: str
    cached: bool
    attempts: int
    latency_s: float
    key: str
    usage: dict = field(default_factory=dict)


def _message_text(data: Any) -> str:
    try:
        content = data["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError) as e:
        raise LLMError(f"chat response has no choices[0].message.content: {str(data)[:200]}") from e
    if isinstance(content, list):  # some servers answer in content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str):
        raise LLMError(f"chat response content is not text: {type(content).__name__}")
    return content


class ChatClient:
    """OpenAI-compatible chat completions with retries and an on-disk cache.

    Attributes:
        config: the resolved configuration.
        requests_sent: HTTP requests sent (attempts included).
        cache_hits: answers served from the cache.
        retries: attempts that were retried.
        consecutive_failures: failed attempts since the last answer (the circuit breaker's count).
    """

    def __init__(self, config: LLMConfig | None = None, sleep=time.sleep):
        self.config = (config or LLMConfig()).resolved()
        self._sleep = sleep
        self.consecutive_failures = 0
        self._open_until = 0.0
        self._opener = urllib.request.build_opener(SameOriginRedirects, DeadlineHTTPHandler,
                                                   DeadlineHTTPSHandler)
        if self.config.api_key:
            warn_plaintext_key(self.config.base_url)
        self.requests_sent = 0
        self.cache_hits = 0
        self.retries = 0

    @property
    def model(self) -> str:
        return str(self.config.model)

    @property
    def endpoint(self) -> str:
        return f"{self.config.base_url}/chat/completions"

    def _params(self, overrides: dict) -> dict:
        p: dict = {"temperature": self.config.temperature}
        if self.config.max_tokens is not None:
            p["max_tokens"] = self.config.max_tokens
        p.update(self.config.extra_body)
        p.update(overrides)
        return p

    def cache_key(self, messages: list[dict], **params) -> str:
        """SHA-256 of the canonical JSON of ``(model, messages, generation parameters)``."""
        blob = json.dumps({"model": self.model, "messages": messages, "params": self._params(params)},
                          sort_keys=True, ensure_ascii=False, separators=(",", ":"))
        return hashlib.sha256(blob.encode("utf-8")).hexdigest()

    def _cache_path(self, key: str) -> Path | None:
        if not self.config.cache_dir:
            return None
        return Path(self.config.cache_dir) / key[:2] / f"{key}.json"

    def _cache_read(self, key: str) -> dict | None:
        path = self._cache_path(key)
        if path is None or not path.exists():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return None  # a damaged entry is treated as a miss and rewritten

    def _cache_write(self, key: str, entry: dict) -> None:
        path = self._cache_path(key)
        if path is None:
            return
        write_json_atomic(path, entry, indent=None, sort_keys=False, ensure_ascii=False)

    def _post(self, body: bytes) -> dict:
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.config.api_key:
            headers["Authorization"] = f"Bearer {self.config.api_key}"
        req = urllib.request.Request(self.endpoint, data=body, headers=headers, method="POST")
        cap = int(self.config.max_response_bytes)
        deadline = Deadline(self.config.timeout_s)
        req.dsg_deadline = deadline
        try:
            with self._opener.open(req, timeout=self.config.timeout_s) as resp:
                n = resp.headers.get("Content-Length")
                if n is not None and n.strip().isdigit() and int(n) > cap:
                    raise LLMError(f"chat response of {int(n)} bytes from {self.endpoint} exceeds "
                                   f"max_response_bytes={cap}")
                chunks, size = [], 0
                while True:
                    chunk = resp.read(min(65536, cap + 1 - size))
                    if not chunk:
                        break
                    chunks.append(chunk)
                    size += len(chunk)
                    if size > cap:
                        raise LLMError(f"chat response from {self.endpoint} exceeds max_response_bytes={cap}")
                raw = b"".join(chunks)
        except LLMError:
            raise
        except urllib.error.HTTPError as e:
            try:  # the start of the error body, read within the deadline
                e.dsg_detail = e.read(200).decode("utf-8", "replace") if e.fp is not None else ""
            except (OSError, http.client.HTTPException):
                e.dsg_detail = ""
            if deadline.expired:
                raise DeadlineExceeded(f"no complete answer within the {self.config.timeout_s}s deadline") from e
            raise
        except Exception as e:
            if deadline.expired:
                raise DeadlineExceeded(f"no complete answer within the {self.config.timeout_s}s deadline") from e
            raise
        finally:
            deadline.cancel()
        if deadline.expired:  # the shutdown looked like the end of a body without a length
            raise DeadlineExceeded(f"no complete answer within the {self.config.timeout_s}s deadline")
        try:
            return json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise LLMError(f"chat response is not JSON: {raw[:200]!r}") from e

    def _trip_breaker(self) -> bool:
        n = self.config.breaker_threshold
        if n and self.consecutive_failures >= n:
            self._open_until = time.monotonic() + self.config.breaker_cooldown_s
            return True
        return False

    def _check_breaker(self) -> None:
        wait = self._open_until - time.monotonic()
        if wait > 0:
            raise LLMUnavailable(f"{self.endpoint} failed {self.consecutive_failures} times in a row; circuit "
                                 f"open, not calling it for another {wait:.1f}s")

    def _delay(self, attempt: int, retry_after: str | None) -> float:
        d = min(self.config.backoff_s * (2.0**attempt), self.config.backoff_max_s)
        if retry_after:
            try:
                d = max(d, min(float(retry_after), self.config.backoff_max_s))
            except ValueError:
                pass
        return d

    def chat(self, messages: list[dict], use_cache: bool = True, **params) -> ChatResult:
        """Send ``messages`` (OpenAI format) and return the assistant's text.

        Args:
            messages: ``[{"role": ..., "content": str | [parts]}]``.
            use_cache: read and write the on-disk cache.
            **params: generation parameters overriding the config (``temperature``, ``max_tokens``...).

        Raises:
            LLMError: after ``max_retries`` retries on 5xx / 429 / timeouts, at once on other 4xx,
                a redirect to another origin or a response without ``choices[0].message.content``.
        """
        if not isinstance(messages, list) or not messages:
            raise ValueError("messages must be a non-empty list of {'role', 'content'} dicts")
        t0 = time.perf_counter()
        key = self.cache_key(messages, **params)
        if use_cache:
            hit = self._cache_read(key)
            if hit is not None and isinstance(hit.get("text"), str):
                self.cache_hits += 1
                return ChatResult(hit["text"], True, 0, time.perf_counter() - t0, key, hit.get("usage") or {})
        self._check_breaker()
        body = json.dumps({"model": self.model, "messages": messages, **self._params(params)}).encode("utf-8")
        last: str = ""
        for attempt in range(self.config.max_retries + 1):
            self.requests_sent += 1
            retry_after = None
            try:
                data = self._post(body)
                self.consecutive_failures = 0
                text = _message_text(data)
                usage = data.get("usage") or {}
                if use_cache:
                    self._cache_write(key, {"model": self.model, "text": text, "usage": usage})
                return ChatResult(text, False, attempt + 1, time.perf_counter() - t0, key, usage)
            except urllib.error.HTTPError as e:
                detail = getattr(e, "dsg_detail", "")
                last = f"HTTP {e.code} from {self.endpoint}: {detail}"
                if not (e.code >= 500 or e.code == 429):
                    self.consecutive_failures = 0  # the server is there and answered
                    raise LLMError(last, status=e.code) from e
                retry_after = e.headers.get("Retry-After") if e.headers else None
                status = e.code
            except TimeoutError as e:
                last, status = f"timeout after {self.config.timeout_s}s from {self.endpoint}: {e}", None
            except urllib.error.URLError as e:
                if isinstance(e.reason, TimeoutError):
                    last = f"timeout after {self.config.timeout_s}s from {self.endpoint}"
                else:
                    last = f"cannot reach {self.endpoint}: {e.reason}"
                status = None
            except (ConnectionError, http.client.HTTPException) as e:
                last, status = f"connection error from {self.endpoint}: {e!r}", None
            self.consecutive_failures += 1
            if self._trip_breaker():
                raise LLMUnavailable(f"{self.endpoint} failed {self.consecutive_failures} times in a row "
                                     f"(last: {last}); not calling it for {self.config.breaker_cooldown_s:g}s",
                                     status=status)
            if attempt < self.config.max_retries:
                self.retries += 1
                self._sleep(self._delay(attempt, retry_after))
        raise LLMError(f"chat request failed after {self.config.max_retries + 1} attempts: {last}", status=status)

