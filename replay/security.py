"""Who may talk to the replay daemon, and what names it accepts.

- The daemon binds 127.0.0.1 by default. Any other address needs a bearer token, read from the
  environment (``HILNAV_REPLAY_TOKEN``) or a file (``--token-file``, first line); with a token set,
  every request (the page, ``/docs`` and ``/metrics`` included) must carry
  ``Authorization: Bearer <token>`` (or ``?token=`` for the page's first load and ``EventSource``,
  which cannot set headers).
- Recording names are one plain file name ``[A-Za-z0-9][A-Za-z0-9._-]*.mcap`` (≤ 128 characters)
  that resolves inside the data directory: no separators, no ``..``, no absolute paths, no symlink
  leaving the directory.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import re
import socket
from pathlib import Path
from typing import Annotated

import pydantic

from nav.exceptions import HilnavError

TOKEN_ENV = "HILNAV_REPLAY_TOKEN"
MIN_TOKEN_CHARS = 16
#: a recording file name: dot-separated parts of letters, digits, '_', '-' (the first starting with
#: a letter or digit), ending in ".mcap"; at most NAME_MAX characters (so no '/', no '..')
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*\.mcap$"
NAME_MAX = 128
NAME_RE = re.compile(NAME_PATTERN)


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and names that resolve only to loopback addresses (``localhost``)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    addrs = {i[4][0] for i in infos}
    return bool(addrs) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)


def host_ok(host: str) -> bool:
    """True if a Host header (``name[:port]``, ``[v6]:port``) names this machine's loopback."""
    h = host.strip()
    if h.startswith("["):
        h = h[1:h.find("]")] if "]" in h else h[1:]
    elif h.count(":") == 1:
        h = h.split(":", 1)[0]
    if h.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def load_token(token_file: str | os.PathLike | None = None, env: dict[str, str] | None = None) -> str | None:
    """The bearer token from ``token_file`` (first line) or the environment; None when neither is set."""
    env = os.environ if env is None else env
    token: str | None
    if token_file is not None:
        p = Path(token_file)
        try:
            if p.stat().st_mode & 0o077:
                raise HilnavError(
                    f"--token-file {str(p)!r} is readable by group or others (mode "
                    f"{p.stat().st_mode & 0o777:o}); `chmod 600 {p}`"
                )
            lines = p.read_text().splitlines()
        except OSError as exc:
            raise HilnavError(f"--token-file {str(p)!r}: {exc.strerror}") from None
        token = lines[0].strip() if lines else ""
        where = f"--token-file {str(p)!r}"
    else:
        token = env.get(TOKEN_ENV)
        if token is None:
            return None
        token = token.strip()
        where = f"${TOKEN_ENV}"
    if len(token) < MIN_TOKEN_CHARS:
        raise HilnavError(
            f"{where}: the token has {len(token)} characters; use at least {MIN_TOKEN_CHARS} "
            "(e.g. `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
        )
    return token


def check_bind(host: str, token: str | None) -> None:
    """Refuse a non-loopback bind without a token (HilnavError saying how to set one)."""
    if not is_loopback(host) and not token:
        raise HilnavError(
            f"--host {host!r} is not a loopback address: the API would be open to the network; "
            f"set a bearer token with ${TOKEN_ENV} or --token-file (or bind 127.0.0.1)"
        )


def token_ok(expected: str, authorization: str | None, query_token: str | None) -> bool:
    """Constant-time check of ``Authorization: Bearer …`` or the ``token`` query parameter."""
    given = None
    if authorization:
        scheme, _, value = authorization.partition(" ")
        if scheme.lower() == "bearer":
            given = value.strip()
    if given is None:
        given = query_token
    if given is None:
        return False
    return hmac.compare_digest(given.encode(), expected.encode())


def check_name(name: str) -> str:
    """``name`` if it is an acceptable recording file name, else HilnavError saying the rule."""
    if not NAME_RE.fullmatch(name) or len(name) > NAME_MAX:
        raise HilnavError(
            f"recording name {name!r} is not allowed: use one file name of letters, digits, '.', '_' "
            "or '-' ending in '.mcap' (at most 128 characters, no '/', no '..', not starting with '.')"
        )
    return name


def _name_value(v: str) -> str:
    try:
        return check_name(v)
    except HilnavError as exc:  # as a pydantic error: a 422 naming the field
        raise ValueError(str(exc)) from None


#: a request field holding a recording name (validated by :func:`check_name`)
RecordingName = Annotated[str, pydantic.AfterValidator(_name_value), pydantic.WithJsonSchema(
    {"type": "string", "pattern": NAME_PATTERN, "maxLength": NAME_MAX, "examples": ["pattern.mcap"]})]


def resolve_in(directory: Path, name: str) -> Path:
    """The path of recording ``name`` inside ``directory``; HilnavError if it would escape it."""
    check_name(name)
    root = directory.resolve()
    p = (root / name).resolve()
    if p.parent != root:
        raise HilnavError(f"recording name {name!r} resolves outside the data directory; pick another name")
    return p
