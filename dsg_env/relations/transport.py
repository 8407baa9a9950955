"""The HTTP transport of the chat client (:mod:`dsg_env.relations.llm_client`), on the standard library:
a total wall-clock deadline per exchange (:class:`Deadline`: a server trickling bytes is cut at it,
not per read), and credentials kept with the configured origin (redirects followed within it only,
:class:`SameOriginRedirects`; a key over plain ``http`` off the machine warns once per host)."""

from __future__ import annotations

import http.client
import ipaddress
import socket
import threading
import time
import urllib.parse
import urllib.request
import warnings

__all__ = [
    "Deadline",
    "DeadlineExceeded",
    "DeadlineHTTPHandler",
    "DeadlineHTTPSHandler",
    "InsecureKeyWarning",
    "LLMError",
    "LLMUnavailable",
    "SameOriginRedirects",
    "redact",
    "warn_plaintext_key",
]


class LLMError(RuntimeError):
    """A chat request failed for good (after the retries, or with a non-retryable status)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.status = status


class LLMUnavailable(LLMError):
    """The circuit breaker is open: the endpoint failed repeatedly and is not called for a while."""


class DeadlineExceeded(TimeoutError):
    """No complete answer within the deadline of one attempt."""


class Deadline:
    """A wall-clock limit on one HTTP exchange: at ``seconds`` its sockets are shut down.

    Per-operation socket timeouts do not bound a server that sends one byte per read; shutting the
    socket down from a timer does: the blocked read returns and the exchange fails.
    """

    def __init__(self, seconds: float):
        self.seconds = float(seconds)
        self.end = time.monotonic() + self.seconds
        self.expired = False
        self._socks: list[socket.socket] = []
        self._lock = threading.Lock()
        self._timer = threading.Timer(self.seconds, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def remaining(self) -> float:
        return max(self.end - time.monotonic(), 1e-3)

    def watch(self, sock: socket.socket) -> None:
        with self._lock:
            self._socks.append(sock)
            if not self.expired:
                return
        self._expire()

    def _expire(self) -> None:
        with self._lock:
            self.expired = True
            socks = list(self._socks)
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cancel(self) -> None:
        self._timer.cancel()


def _deadline_connection(base: type[http.client.HTTPConnection], deadline: Deadline):
    class Conn(base):  # type: ignore[valid-type, misc]
        def __init__(self, *args, **kwargs):
            t = kwargs.get("timeout")
            t = float(t) if isinstance(t, (int, float)) else deadline.seconds
            kwargs["timeout"] = min(t, deadline.remaining())
            super().__init__(*args, **kwargs)

            def create(*a, **k):
                sock = socket.create_connection(*a, **k)
                deadline.watch(sock)
                return sock

            self._create_connection = create

        def connect(self):
            super().connect()
            deadline.watch(self.sock)  # the TLS socket, where there is one

    return Conn


class DeadlineHTTPHandler(urllib.request.HTTPHandler):
    def http_open(self, req):
        return self.do_open(_deadline_connection(http.client.HTTPConnection, req.dsg_deadline), req)


class DeadlineHTTPSHandler(urllib.request.HTTPSHandler):
    def https_open(self, req):
        return self.do_open(_deadline_connection(http.client.HTTPSConnection, req.dsg_deadline), req,
                            context=self._context)


class InsecureKeyWarning(UserWarning):
    """An API key is sent unencrypted (plain ``http``) to a host that is not the loopback."""


def _origin(url: str) -> tuple[str, str, int | None]:
    """``(scheme, host, port)`` of a URL, the port defaulted by the scheme."""
    u = urllib.parse.urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = None
    scheme = u.scheme.lower()
    return scheme, (u.hostname or "").lower(), port or {"http": 80, "https": 443}.get(scheme)


def redact(url: str) -> str:
    """The URL with any ``user:password@`` replaced by ``***@`` (for error messages)."""
    u = urllib.parse.urlsplit(url)
    if "@" not in u.netloc:
        return url
    return urllib.parse.urlunsplit(u._replace(netloc="***@" + u.netloc.rsplit("@", 1)[1]))


def _is_loopback(host: str) -> bool:
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


_WARNED_PLAINTEXT: set[str] = set()


def warn_plaintext_key(base_url: str) -> None:
    """Warn (once per host and process) when a key would travel over plain http off the machine."""
    scheme, host, port = _origin(base_url)
    if scheme != "http" or _is_loopback(host) or host in _WARNED_PLAINTEXT:
        return
    _WARNED_PLAINTEXT.add(host)
    warnings.warn(f"the LLM API key is sent unencrypted over plain http to {host}:{port}; use https:// "
                  "for a server that is not on this machine", InsecureKeyWarning, stacklevel=3)


class SameOriginRedirects(urllib.request.HTTPRedirectHandler):
    """Follow redirects within the request's origin only; 307/308 keep the method and body.

    A redirect to another origin is refused with :class:`LLMError`: following it would hand the
    request and its ``Authorization`` header to a host the user did not configure.
    """

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        newurl = urllib.parse.urljoin(req.full_url, newurl)
        if _origin(newurl) != _origin(req.full_url) or urllib.parse.urlsplit(newurl).username is not None:
            fp.close()
            s, h, p = _origin(newurl)
            raise LLMError(f"refusing to follow HTTP {code} redirect from {redact(req.full_url)} to another "
                           f"origin ({s}://{h}:{p}): the request and its API key stay with the configured "
                           "server; set base_url to the new address if you trust it", status=code)
        if code in (307, 308):
            fp.close()
            new = urllib.request.Request(newurl, data=req.data, headers=dict(req.header_items()),
                                         origin_req_host=req.origin_req_host, unverifiable=True,
                                         method=req.get_method())
        else:
            new = super().redirect_request(req, fp, code, msg, headers, newurl)
        if new is not None:
            new.dsg_deadline = req.dsg_deadline
        return new
