"""Who may open the view: the Host and Origin checks and the optional token (docs/trust.md).

A browser lets any web page open a WebSocket to 127.0.0.1, and sends the page's own origin
with it; a DNS-rebinding page reaches the view under the attacker's host name. So:

- Host must be an IP address (a rebinding page always arrives under a name) or a name the
  operator allowed: localhost, the `--host` the view binds to, and `allowed_hosts`.
- Origin, which browsers send and other clients (Python, Node, Foxglove desktop) need not:
  absent, or on a host of the allow-list (any port: the view's own page, a local Lichtblick),
  or the host the request itself reached (the page served by this machine, watched from
  another one), or one of `allowed_origins` exactly ('https://app.foxglove.dev').
- With a `token`, every request must carry it (`?token=` in the URL, which browsers and
  Foxglove can send, or `Authorization: Bearer`), compared in constant time.

Plain functions of the request (ws.Request), no sockets: the gate and the page server both
ask `refusal`.
"""

from __future__ import annotations

import hmac
import ipaddress
from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

from delfly_bringup.view.ws import HandshakeError, Request

LOCAL_NAMES = ('localhost', '127.0.0.1', '::1')
WILDCARDS = ('', '0.0.0.0', '::')


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def host_name(value: str) -> str:
    """'Example.COM:8765' -> 'example.com'; '[::1]:80' -> '::1' (lower case, no port)."""
    value = value.strip().lower()
    if value.startswith('['):
        return value[1:].partition(']')[0]
    if value.count(':') == 1:
        return value.partition(':')[0]
    return value  # a bare IPv6 address or a name without a port


@dataclass(frozen=True)
class AccessRules:
    """The allow-lists and the token of one view (see the module docstring)."""

    hosts: frozenset[str]
    origins: frozenset[str]
    token: str = ''

    @classmethod
    def build(
        cls,
        bind_host: str,
        allowed_hosts: Iterable[str] = (),
        allowed_origins: Iterable[str] = (),
        token: str = '',
    ) -> AccessRules:
        names = {*LOCAL_NAMES, *(host_name(h) for h in allowed_hosts if h.strip())}
        if bind_host not in WILDCARDS:
            names.add(host_name(bind_host))
        origins = {o.strip().rstrip('/').lower() for o in allowed_origins if o.strip()}
        return cls(frozenset(names), frozenset(origins), token)

    def host_allowed(self, name: str) -> bool:
        return name in self.hosts or _is_ip(name)

    def refusal(self, request: Request) -> tuple[int, str] | None:
        """None when the request may go on, else (HTTP status, reason for the log)."""
        try:
            host = request.header('Host')
            origin = request.header('Origin')
            authorization = request.header('Authorization')
        except HandshakeError as exc:
            return exc.status, exc.reason
        if host is None:
            return 400, 'no Host header'
        reached = host_name(host)
        if not self.host_allowed(reached):
            return 403, f'Host {host!r} is not allowed (allowed_hosts)'
        if origin is not None and not self.origin_allowed(origin, reached):
            return 403, f'Origin {origin!r} is not allowed (allowed_origins)'
        if self.token:
            given = request.query('token')
            if given is None and authorization and authorization.startswith('Bearer '):
                given = authorization[len('Bearer ') :].strip()
            if given is None:
                return 401, 'no token (this view wants ?token=...)'
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return 401, 'wrong token'
        return None

    def origin_allowed(self, origin: str, reached: str) -> bool:
        text = origin.strip().rstrip('/').lower()
        if text in self.origins:
            return True
        parts = urlsplit(text)
        if parts.scheme not in ('http', 'https') or not parts.hostname:
            return False  # 'null' (sandboxed frames of any page), file://: only if listed
        return parts.hostname in self.hosts or parts.hostname == reached
