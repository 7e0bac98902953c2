"""Browser-origin protection of the server: Host and Origin checks for HTTP and websockets.

A server on loopback is reachable from every web page the user opens: a page may send a
``text/plain`` POST without a preflight, open websockets to any address, and, by DNS rebinding,
make its own host name point at 127.0.0.1. The rules, applied to every request before any route
(token or not, so that a leaked ``?token=`` link is not enough either):

- **Host** (DNS rebinding): when the server listens on a loopback address, the ``Host`` header
  must name a loopback host (``localhost``, ``*.localhost``, ``127.0.0.0/8``, ``[::1]``), a host
  of an allowed origin, or one of ``allowed_hosts``; otherwise 421 (HTTP) or a refused handshake.
  A server on a public interface (which needs a token) accepts any ``Host``.
- **Origin** (cross-site requests): every write (an HTTP method other than GET, HEAD and
  OPTIONS) and every websocket handshake that carries an ``Origin`` must come from the server's
  own origin (the same scheme, host and port as the request's ``Host``) or from a configured
  origin (``augmap serve --allow-origin http://host:port``); ``Origin: null`` is refused. A write
  without ``Origin`` but with ``Sec-Fetch-Site: cross-site`` or ``same-site`` is refused too.
  Clients that are not browsers (curl, roslibpy, ROS#, robots) send no ``Origin`` and pass.
- JSON bodies must say ``Content-Type: application/json`` (checked where bodies are read, see
  :func:`require_json_content`): browsers can send ``text/plain`` across origins without asking.

Refusals are answered ``{"error": "..."}`` with status 403 (421 for a foreign ``Host``) and
logged once per (reason, origin).
"""

from __future__ import annotations

import ipaddress
import json
import logging
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

log = logging.getLogger("augmap.server")

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def split_host(host: str) -> tuple[str, int | None]:
    """``"127.0.0.1:8765"`` -> ("127.0.0.1", 8765); ``"[::1]:80"`` -> ("::1", 80); lower case."""
    h = host.strip().lower()
    port: int | None = None
    if h.startswith("["):
        end = h.find("]")
        if end < 0:
            return h, None
        name, rest = h[1:end], h[end + 1 :]
        if rest.startswith(":") and rest[1:].isdigit():
            port = int(rest[1:])
        return name, port
    if h.count(":") == 1:
        name, _, p = h.partition(":")
        if p.isdigit():
            port = int(p)
        return name.rstrip("."), port
    return h.rstrip("."), None


def is_loopback_host(name: str) -> bool:
    """``localhost``, ``*.localhost`` (RFC 6761), 127.0.0.0/8 and ::1."""
    n = name.strip("[]").lower().rstrip(".")
    if n == "localhost" or n.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(n).is_loopback
    except ValueError:
        return False


def normalise_origin(origin: str) -> str | None:
    """``scheme://host[:port]`` with the default port made explicit, or None when malformed."""
    try:
        u = urlsplit(origin.strip())
        port = u.port
    except ValueError:
        return None
    if u.scheme not in _DEFAULT_PORTS or not u.hostname or u.path not in ("", "/"):
        return None
    host = u.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    return f"{u.scheme}://{host}:{port or _DEFAULT_PORTS[u.scheme]}"


@dataclass(frozen=True)
class OriginPolicy:
    """Which Host headers and Origins a server accepts.

    Attributes:
        allow_origins: extra origins allowed to write (``http://host:port``), normalised.
        allowed_hosts: extra host names accepted in ``Host``.
        check_host: False for a server on a public interface (any ``Host``).
    """

    allow_origins: frozenset[str] = frozenset()
    allowed_hosts: frozenset[str] = frozenset()
    check_host: bool = True
    _seen: set[tuple[str, str]] = field(default_factory=set, compare=False, repr=False)

    @staticmethod
    def build(
        allow_origins: Iterable[str] = (),
        allowed_hosts: Iterable[str] = (),
        check_host: bool = True,
    ) -> OriginPolicy:
        """A policy from command-line values; ValueError names an origin that is not one."""
        origins = set()
        hosts = {h.strip("[]").lower() for h in allowed_hosts}
        for o in allow_origins:
            n = normalise_origin(o)
            if n is None:
                raise ValueError(f"not an origin (scheme://host[:port]): {o!r}")
            origins.add(n)
            hosts.add(split_host(n.split("://", 1)[1])[0].strip("[]"))
        return OriginPolicy(frozenset(origins), frozenset(hosts), check_host)

    def host_ok(self, host: str | None) -> bool:
        """Whether a ``Host`` header names this server (loopback, or an allowed host)."""
        if not self.check_host:
            return True
        if not host:
            return False
        name, _ = split_host(host)
        return is_loopback_host(name) or name.strip("[]") in self.allowed_hosts

    def origin_ok(self, origin: str, host: str | None, scheme: str) -> bool:
        """Whether a request from ``origin`` may write: an allowed origin, or the server's own."""
        n = normalise_origin(origin)
        if n is None:
            return False
        if n in self.allow_origins:
            return True
        if not host or not self.host_ok(host):
            return False
        name, port = split_host(host)
        base = "https" if scheme in ("https", "wss") else "http"
        if ":" in name:
            name = f"[{name}]"
        own = f"{base}://{name}:{port or _DEFAULT_PORTS[base]}"
        return n == own

    def refusal(self, scope: Scope) -> tuple[int, str] | None:
        """(status, reason) when the request must be refused, else None."""
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = headers.get("host")
        if not self.host_ok(host):
            return 421, (
                f"Host {str(host)[:80]!r} is not this server's name (DNS rebinding protection): "
                "use http://127.0.0.1:PORT/ or http://localhost:PORT/"
            )
        is_ws = scope["type"] == "websocket"
        if not is_ws and scope.get("method", "GET") in SAFE_METHODS:
            return None
        origin = headers.get("origin")
        if origin is not None:
            if not self.origin_ok(origin, host, str(scope.get("scheme", "http"))):
                return 403, (
                    f"requests from the web page origin {origin[:80]!r} are refused; start "
                    "augmap serve with --allow-origin ORIGIN to allow that page"
                )
            return None
        site = headers.get("sec-fetch-site")
        if site in ("cross-site", "same-site"):
            return 403, f"a {site} browser request without Origin is refused"
        return None

    def log_once(self, reason: str, origin: str) -> None:
        """Log a refusal once per (reason, origin), up to 1000 distinct ones."""
        key = (reason[:40], origin[:80])
        if key not in self._seen and len(self._seen) < 1000:
            self._seen.add(key)
            log.warning("refused: %s", reason)


class OriginGuard:
    """ASGI middleware applying an :class:`OriginPolicy` to HTTP requests and websockets."""

    def __init__(self, app: ASGIApp, policy: OriginPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, or answer 421/403 with the reason (before any handler runs)."""
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refused = self.policy.refusal(scope)
        if refused is None:
            await self.app(scope, receive, send)
            return
        status, reason = refused
        origin = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"origin"), "")
        self.policy.log_once(reason, origin)
        body = json.dumps({"error": reason}).encode()
        if scope["type"] == "websocket":
            # refused before accept: the client sees an HTTP 403 answer to its handshake
            await receive()  # websocket.connect
            if "websocket.http.response" in scope.get("extensions", {}):
                await send(
                    {
                        "type": "websocket.http.response.start",
                        "status": 403,
                        "headers": [(b"content-type", b"application/json")],
                    }
                )
                await send({"type": "websocket.http.response.body", "body": body})
            else:
                await send({"type": "websocket.close", "code": 1008, "reason": reason[:120]})
            return
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


def is_json_content_type(value: str | None) -> bool:
    """``application/json`` or ``application/<x>+json``, with any parameters."""
    if not value:
        return False
    media = value.split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )
