"""Who may open the page (pure core).

* The page listens on 127.0.0.1 by default and then needs no token (only this machine's
  users reach it).  Binding any other address (another interface, 0.0.0.0, even another
  loopback address) requires a token of at least :data:`MIN_TOKEN_LEN` characters; the
  service refuses to start without one.
* When a token is configured, every HTTP request and the WebSocket must carry it: as the
  ``token`` query parameter (the operator opens ``http://host:8080/?token=...``), as the
  cookie the page gets on that first load, or as ``Authorization: Bearer ...``.  Tokens are
  compared in constant time.
* The WebSocket also refuses a foreign ``Origin`` (another site's page driving this one).
"""

from __future__ import annotations

import hmac
import secrets
from collections.abc import Mapping
from urllib.parse import urlsplit

TOKEN_FREE_HOSTS = ("127.0.0.1", "::1", "localhost")
MIN_TOKEN_LEN = 16
COOKIE = "zenav_gs_token"


class AuthError(ValueError):
    """Configuration that would expose the page without protection."""


def check_bind(host: str, token: str | None) -> str | None:
    """The token to enforce (None: none needed); raises when ``host`` needs one and none is set."""
    tok = (token or "").strip() or None
    if tok is not None and len(tok) < MIN_TOKEN_LEN:
        raise AuthError(f"the ground station token must have at least {MIN_TOKEN_LEN} characters")
    if host not in TOKEN_FREE_HOSTS and tok is None:
        raise AuthError(f"binding {host!r} exposes the page beyond this machine: set "
                        f"services.ground_station.token (e.g. {secrets.token_urlsafe(18)!r}) "
                        f"or bind 127.0.0.1")
    return tok


def new_token() -> str:
    return secrets.token_urlsafe(24)


def presented_tokens(query: Mapping[str, str], cookies: Mapping[str, str],
                     headers: Mapping[str, str]) -> list[str]:
    out = []
    if "token" in query:
        out.append(query["token"])
    if COOKIE in cookies:
        out.append(cookies[COOKIE])
    auth = headers.get("Authorization", "")
    if auth.startswith("Bearer "):
        out.append(auth[7:])
    return out


def token_ok(expected: str | None, presented: list[str]) -> bool:
    """True when no token is required or one presented token matches."""
    if expected is None:
        return True
    want = expected.encode()
    return any(hmac.compare_digest(want, p.encode("utf-8", "replace")) for p in presented)


def origin_ok(origin: str | None, host_header: str | None) -> bool:
    """A WebSocket from our own page (same host:port) or from a non-browser client."""
    if not origin:
        return True
    if origin == "null" or not host_header:
        return False
    try:
        return urlsplit(origin).netloc.lower() == host_header.lower()
    except ValueError:
        return False
