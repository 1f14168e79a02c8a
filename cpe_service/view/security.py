"""Who may change the daemon's state from a page: the view's control guard.

The view is read-only for anyone who can reach it; a *control* (new track,
reset coverage, still capture, heading hint) passes only when every check holds:

1. **a page this view served**: the request carries the view's session nonce
   (``X-CPE-Nonce``, a random value written into the pages it serves; another
   site's page cannot read it) and, when the browser sends one, an ``Origin``
   equal to this view's own origin;
2. **a name it answers to**: on the default loopback listener the ``Host`` must be a
   loopback name (``localhost``, ``127.0.0.1``, ``[::1]``), so a DNS-rebinding page
   cannot pose as the view;
3. **the token**: when the view listens on any other address than 127.0.0.1, ::1 or
   localhost (127.0.0.2 and 0.0.0.0 included), controls need the token given with
   ``--token``; without one the view is read-only there.  A token given on a
   loopback listener is required too.

:func:`parse_listen` reads ``HOST:PORT``.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field

from ..errors import ConfigurationError

#: The listeners that count as "this machine only" (the issue's default is 127.0.0.1).
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "::1", "localhost"})
_LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "[::1]"})

DEFAULT_LISTEN = "127.0.0.1:8080"


def parse_listen(text: str) -> tuple[str, int]:
    """``"127.0.0.1:8080"``, ``"[::1]:8080"``, ``"0.0.0.0:80"`` or ``"8080"`` -> (host, port).

    Raises:
        ConfigurationError: not HOST:PORT with a port in 0-65535 (0: any free port)."""
    s = text.strip()
    if s.isdigit():
        host, port_s = "127.0.0.1", s
    elif s.startswith("["):
        host, sep, rest = s[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise ConfigurationError(f"--listen {text!r}: write an IPv6 address as [::1]:8080")
        port_s = rest[1:]
    else:
        host, sep, port_s = s.rpartition(":")
        if not sep or not host:
            raise ConfigurationError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    if not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise ConfigurationError(f"--listen {text!r}: the port must be a number 0-65535 (0: any free port)")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError as exc:
            raise ConfigurationError(f"--listen {text!r}: {host!r} is not an IP address (or localhost)") from exc
    return host, int(port_s)


def _same(given: str, secret: str) -> bool:
    """Constant-time comparison of a header with a secret (any characters)."""
    return hmac.compare_digest(given.encode("utf-8", "replace"), secret.encode("utf-8"))


def url_host(host: str) -> str:
    """A host as it is written in a URL (IPv6 in brackets)."""
    return f"[{host}]" if ":" in host else host


@dataclass
class Guard:
    """The control checks of the module doc for one listener.

    Args:
        listen_host: the address the view listens on.
        token: the controls' token (None: no token).
    """

    listen_host: str
    token: str | None = None
    nonce: str = field(default_factory=lambda: secrets.token_urlsafe(24))

    @property
    def loopback(self) -> bool:
        """True on 127.0.0.1, ::1 or localhost (controls need no token there)."""
        return self.listen_host in LOOPBACK_HOSTS

    @property
    def controls_enabled(self) -> bool:
        """False: a read-only view (another address and no token)."""
        return self.loopback or bool(self.token)

    @property
    def needs_token(self) -> bool:
        return bool(self.token)

    def describe(self) -> str:
        """What the page says about its controls."""
        if not self.controls_enabled:
            return (
                f"read-only: this view listens on {self.listen_host}, not on this machine only; "
                "restart it with --token to allow controls"
            )
        return "controls need the token" if self.needs_token else "controls enabled (this machine only)"

    def check_host(self, host_header: str | None) -> str | None:
        """None when the ``Host`` is acceptable, else why not."""
        if not self.loopback or self.needs_token:
            return None
        name = (host_header or "").strip().lower()
        if name.startswith("["):
            name = name.partition("]")[0] + "]"
        else:
            name = name.rpartition(":")[0] if name.count(":") == 1 else name
        if name in _LOOPBACK_NAMES or name == self.listen_host:
            return None
        return f"Host {host_header!r} is not this machine's loopback name (localhost, 127.0.0.1)"

    def check_origin(self, origin: str | None, scheme: str, host_header: str | None) -> str | None:
        """None when the request comes from this view's own origin (or says nothing, as a
        non-browser client does), else why not."""
        if origin is None:
            return None
        if origin == f"{scheme}://{host_header}":
            return None
        return f"Origin {origin!r} is not this view ({scheme}://{host_header})"

    def check_control(self, headers: Mapping[str, str], scheme: str, host_header: str | None) -> str | None:
        """None when a control request may pass, else the refusal's reason."""
        if not self.controls_enabled:
            return self.describe()
        why = self.check_host(host_header) or self.check_origin(headers.get("Origin"), scheme, host_header)
        if why:
            return why
        if not _same(headers.get("X-CPE-Nonce", ""), self.nonce):
            return "this request does not come from a page this view served (reload the page)"
        if self.token and not _same(headers.get("X-CPE-Token", ""), self.token):
            return "wrong or missing token: enter the token given to cpe view with --token"
        return None
