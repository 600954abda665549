"""uvicorn's HTTP/1.1 protocol (httptools) with the two limits it does not have on the request head.

- Size: httptools accepts request lines and headers of any length, so one connection could send
  gigabytes of headers into memory. Past ``max_head_bytes`` (URL plus headers) the request gets
  ``431 Request Header Fields Too Large`` and the connection is closed.
- Time: uvicorn's keep-alive timeout only runs between requests, and any byte cancels it, so a
  client that opens connections and trickles (or never sends) a request holds them forever. The
  head of each request must be complete within ``head_timeout_s`` of the connection opening or of
  the previous answer, else ``408 Request Timeout`` and the connection is closed.

Bodies are limited elsewhere (``max_body_bytes``, read by the routes).
"""

from __future__ import annotations

import logging

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger("server.http")


def _answer(status: bytes, message: bytes) -> bytes:
    return (
        b"HTTP/1.1 " + status + b"\r\ncontent-type: text/plain; charset=utf-8\r\nconnection: close\r\n"
        b"content-length: " + str(len(message)).encode() + b"\r\n\r\n" + message
    )


class _HeadTooLarge(Exception):
    pass


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    max_head_bytes = 64 * 1024
    head_timeout_s = 10.0

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._head_bytes = 0
        self._answered_early = False
        self._head_timer = None
        self._arm_head_timer()

    def connection_lost(self, exc) -> None:
        self._cancel_head_timer()
        super().connection_lost(exc)

    # --- the time limit ------------------------------------------------------------------------

    def _arm_head_timer(self) -> None:
        self._cancel_head_timer()
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_timed_out)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.transport.is_closing() or (self.cycle is not None and not self.cycle.response_complete):
            return  # a request is being handled: the app and the body reader have their own limits
        self._refuse(b"408 Request Timeout", b"the request head did not arrive in time")

    def on_headers_complete(self) -> None:
        self._cancel_head_timer()
        super().on_headers_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_head_timer()  # the next request's head must come in time too

    # --- the size limit ------------------------------------------------------------------------

    def on_message_begin(self) -> None:
        self._head_bytes = 0
        super().on_message_begin()

    def _count(self, n: int) -> None:
        self._head_bytes += n
        if self._head_bytes > self.max_head_bytes:
            self._refuse(b"431 Request Header Fields Too Large",
                         f"the request line and headers are over {self.max_head_bytes} bytes".encode())
            raise _HeadTooLarge()  # stops the parser; data_received then ends the connection

    def on_url(self, url: bytes) -> None:
        self._count(len(url))
        super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        self._count(len(name) + len(value) + 4)
        super().on_header(name, value)

    def send_400_response(self, msg: str) -> None:
        if not self._answered_early:  # not when the parser stopped because of our own refusal
            super().send_400_response(msg)

    def _refuse(self, status: bytes, message: bytes) -> None:
        if self._answered_early or self.transport.is_closing():
            return
        self._answered_early = True
        client = "%s:%d" % self.client if self.client else "?"
        log.warning("HTTP %s from %s: %s", status.decode(), client, message.decode())
        self.transport.write(_answer(status, message))
        self.transport.close()


def guarded_protocol(max_head_bytes: int, head_timeout_s: float) -> type[GuardedHttpToolsProtocol]:
    """The protocol class for ``uvicorn.Config(http=...)`` with these limits."""
    return type(
        "GuardedHttpToolsProtocol",
        (GuardedHttpToolsProtocol,),
        {"max_head_bytes": max_head_bytes, "head_timeout_s": head_timeout_s},
    )
