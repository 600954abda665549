"""Bearer-token access control, the same for HTTP and gRPC.

Tokens come from ``INTERACT_AUTH_TOKENS`` (comma-separated) and/or ``INTERACT_AUTH_TOKEN_FILE`` (one
per line, ``#`` comments); with neither, authentication is off. The file is re-read when it changes
(checked at most once a second), so tokens rotate without a restart.

A presented token is compared with every known token, each comparison ``hmac.compare_digest`` over
SHA-256 digests, so the time taken says nothing about which token nearly matched or how long the
tokens are. Refusals say only "unauthenticated": nothing about why.
"""

from __future__ import annotations

import fnmatch
import hashlib
import hmac
import logging
import os
import threading
import time
from pathlib import Path
from typing import Iterable

from server.config import Settings

log = logging.getLogger("server.auth")

FILE_CHECK_S = 1.0
SCHEME = "bearer"


def _digest(token: str | bytes) -> bytes:
    return hashlib.sha256(token.encode() if isinstance(token, str) else token).digest()


def read_token_file(path: Path) -> list[str]:
    """Tokens of a file: one per line; blank lines and ``#`` comments skipped."""
    tokens = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            tokens.append(line)
    return tokens


def bearer_token(header: str | bytes | None) -> bytes | None:
    """The token of an ``Authorization: Bearer <token>`` value (scheme case-insensitive), else None."""
    if not header:
        return None
    if isinstance(header, str):
        header = header.encode("latin-1", "replace")
    scheme, _, token = header.strip().partition(b" ")
    if scheme.lower() != SCHEME.encode() or not token.strip():
        return None
    return token.strip()


class TokenSet:
    """The accepted tokens (as digests); ``enabled`` is False when there are none configured."""

    def __init__(self, tokens: Iterable[str] = (), token_file: Path | None = None):
        self._static = [t.strip() for t in tokens if t.strip()]
        self._file = token_file
        self._file_stamp: tuple[int, int] | None = None
        self._next_check = 0.0
        self._lock = threading.Lock()
        self._digests: tuple[bytes, ...] = ()
        self.enabled = bool(self._static) or token_file is not None
        self._reload(force=True)
        if self.enabled and not self._digests:
            # Configured but empty: refuse everyone rather than silently opening the door.
            log.warning("authentication is on but no token is configured: every protected call is refused")

    @classmethod
    def from_settings(cls, settings: Settings) -> "TokenSet":
        return cls(settings.auth_tokens.split(","), settings.auth_token_file)

    def _reload(self, force: bool = False) -> None:
        tokens = list(self._static)
        if self._file is not None:
            try:
                stat = os.stat(self._file)
                stamp = (stat.st_mtime_ns, stat.st_size)
                if not force and stamp == self._file_stamp:
                    return
                tokens += read_token_file(self._file)
                self._file_stamp = stamp
            except OSError as error:
                if force:
                    raise ValueError(f"auth_token_file {self._file}: {error.strerror or error}") from None
                log.error("token file %s unreadable (%s); keeping the tokens read before", self._file, error)
                return
            if not force:
                log.info("token file %s re-read: %d tokens", self._file, len(tokens))
        self._digests = tuple(_digest(t) for t in tokens)

    def _maybe_reload(self) -> None:
        if self._file is None:
            return
        now = time.monotonic()
        if now < self._next_check:
            return
        with self._lock:
            if now < self._next_check:
                return
            self._next_check = now + FILE_CHECK_S
            self._reload()

    def accepts(self, token: str | bytes | None) -> bool:
        """True if ``token`` is one of the configured tokens (every token is compared, always)."""
        self._maybe_reload()
        if token is None:
            return False
        presented = _digest(token)
        match = False
        for known in self._digests:
            match |= hmac.compare_digest(presented, known)
        return match

    def accepts_header(self, header: str | bytes | None) -> bool:
        return self.accepts(bearer_token(header))


class OpenPaths:
    """HTTP paths that need no token: exact paths or ``fnmatch`` globs (``/v2/health/*``)."""

    def __init__(self, patterns: Iterable[str]):
        patterns = [p.strip() for p in patterns if p.strip()]
        self._exact = frozenset(p for p in patterns if not any(c in p for c in "*?["))
        self._globs = tuple(p for p in patterns if p not in self._exact)

    @classmethod
    def from_setting(cls, text: str) -> "OpenPaths":
        return cls(text.split(","))

    def __contains__(self, path: str) -> bool:
        return path in self._exact or any(fnmatch.fnmatchcase(path, g) for g in self._globs)


def open_grpc_services(text: str) -> frozenset[str]:
    """gRPC service names (``grpc.health.v1.Health``) that need no token."""
    return frozenset(s.strip().strip("/") for s in text.split(",") if s.strip())
