"""API tokens of the calibration service (issue 26, "who may do what"): one token per user and
role, stored hashed in the service's data folder.

A token is ``pbcal_`` + 43 URL-safe characters (secrets.token_urlsafe(32): 256 random bits),
printed once when it is made (`add_token`) and never stored: the file keeps its SHA-256
digest. A slow password hash (scrypt, argon2) protects guessable secrets; a 256-bit random
token cannot be guessed, so one SHA-256 is enough and checking a request costs microseconds.
A request's token is looked up by its digest and compared with hmac.compare_digest.

Roles, each allowing what the ones before it allow: ``viewer`` (read jobs, results, the
history, the dashboard), ``submitter`` (also submit jobs), ``admin`` (also manage tokens).

The file (TOKENS_FILE in the data folder) is JSON, {"version": 1, "tokens": [{name, role,
sha256, created}]}, written atomically (scenarios.atomic) under an exclusive lock
(``.tokens.lock``: concurrent `add_token`s of several processes all land), mode 0600. A
damaged or foreign file is refused by name (TokenStoreError), never overwritten.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import hmac
import json
import os
import re
import secrets
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from pbcal.scenarios.atomic import atomic_write_text

ROLES = ("viewer", "submitter", "admin")
TOKENS_FILE = "tokens.json"
PREFIX = "pbcal_"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")
_VERSION = 1


class TokenStoreError(ValueError):
    """The token file cannot be used (damaged, foreign, unreadable), or a request to it is
    invalid (an unknown role, a bad or duplicate name); the message names the file or the name."""


@dataclass(frozen=True)
class Principal:
    """The user a valid token belongs to."""

    name: str
    role: str

    def may(self, role: str) -> bool:
        """This user's role allows what `role` allows (ROLES order)."""
        return ROLES.index(self.role) >= ROLES.index(role)


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


def _path(data_dir: str | os.PathLike[str]) -> str:
    return os.path.join(os.fspath(data_dir), TOKENS_FILE)


def _read(path: str) -> list[dict[str, Any]]:
    """The entries of the token file `path` ([] when it does not exist yet)."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TokenStoreError(f"{path}: not a readable pbcal token file ({exc})") from None
    entries = doc.get("tokens") if isinstance(doc, dict) and doc.get("version") == _VERSION else None
    if not isinstance(entries, list) or not all(
            isinstance(e, dict) and isinstance(e.get("name"), str) and e.get("role") in ROLES
            and isinstance(e.get("sha256"), str) and re.fullmatch(r"[0-9a-f]{64}", e["sha256"]) for e in entries):
        raise TokenStoreError(f"{path}: not a pbcal token file (version {_VERSION}); refused, left as it is")
    return entries


@contextlib.contextmanager
def _locked(data_dir: str | os.PathLike[str]) -> Iterator[str]:
    """The token file's path, with the store's exclusive lock held for the block."""
    os.makedirs(data_dir, exist_ok=True)
    fd = os.open(os.path.join(os.fspath(data_dir), ".tokens.lock"), os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield _path(data_dir)
    finally:
        os.close(fd)


def _write(path: str, entries: list[dict[str, Any]]) -> None:
    atomic_write_text(path, json.dumps({"version": _VERSION, "tokens": entries}, indent=1) + "\n")
    os.chmod(path, 0o600)


def add_token(data_dir: str | os.PathLike[str], name: str, role: str) -> str:
    """Make a token for user `name` with `role` and return it (the only time it is seen);
    its digest is stored. A name holds one token: a second for the same name is refused
    (remove_token first)."""
    if role not in ROLES:
        raise TokenStoreError(f"unknown role {role!r}; use one of {', '.join(ROLES)}")
    if not _NAME.fullmatch(name):
        raise TokenStoreError(f"bad user name {name!r}: 1-64 characters of letters, digits and _ . @ -, "
                              f"starting with a letter or digit")
    token = PREFIX + secrets.token_urlsafe(32)
    with _locked(data_dir) as path:
        entries = _read(path)
        if any(e["name"] == name for e in entries):
            raise TokenStoreError(f"user {name!r} already has a token in {path}; remove it first")
        created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        _write(path, entries + [{"name": name, "role": role, "sha256": _digest(token), "created": created}])
    return token


def remove_token(data_dir: str | os.PathLike[str], name: str) -> None:
    """Remove the token of user `name` (TokenStoreError when there is none)."""
    with _locked(data_dir) as path:
        entries = _read(path)
        kept = [e for e in entries if e["name"] != name]
        if len(kept) == len(entries):
            raise TokenStoreError(f"user {name!r} has no token in {path}")
        _write(path, kept)


def list_tokens(data_dir: str | os.PathLike[str]) -> list[dict[str, str]]:
    """[{name, role, created}] of the stored tokens (never their digests)."""
    return [{"name": e["name"], "role": e["role"], "created": str(e.get("created", ""))} for e in _read(_path(data_dir))]


def authenticate(data_dir: str | os.PathLike[str], token: str | None) -> Principal | None:
    """The user of `token`, or None (no token, an unknown or malformed one)."""
    if not token or not token.startswith(PREFIX) or len(token) > 256:
        return None
    digest = _digest(token)
    found = None
    for e in _read(_path(data_dir)):
        if hmac.compare_digest(e["sha256"], digest):
            found = Principal(e["name"], e["role"])
    return found
