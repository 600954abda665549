"""uvicorn's HTTP/1.1 protocol (httptools) with the two limits it does not have on the request head.

- Size: httptools accepts request lines and headers of any length, so one connection could send
  gigabytes of headers into memory. Past ``max_head_bytes`` (URL plus headers) the request gets
  ``431 Request Header Fields Too Large`` and the connection is closed.
- Time: uvicorn's keep-alive timeout only runs between requests, and any byte cancels it, so a
  client that opens connections and trickles (or never sends) a request holds them forever. A
  request's head must be complete within ``head_timeout_s`` of the connection opening or of its
  first byte, and its body within ``body_timeout_s`` of the head; else ``408 Request Timeout`` and
  the connection is closed (a route still waiting for the body sees the client gone).

The timers cost nothing on the usual path: they are armed only when a read leaves a head or a body
unfinished (and once per connection, for one that sends nothing at all). Body sizes are limited
elsewhere (``max_body_bytes``, read by the routes).

It also serves, as plain HTTP/1.1, a request that offers to switch protocols to one it does not take
(``Upgrade: h2c``, which Java's ``HttpClient``, Spring's ``RestClient`` and ``curl --http2`` send by
default), as RFC 9110 section 7.8 lets a server do. httptools ends such a request at its head: the
route saw an empty body and said so, and a body sent after the head was read as the next request.
The head is handed again, without the offer, to a new parser, which reads the body into the request
already started and the connection's later requests as usual. WebSocket offers take uvicorn's path.
"""

from __future__ import annotations

import logging

import httptools
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger("server.http")


def _answer(status: bytes, message: bytes) -> bytes:
    return (
        b"HTTP/1.1 " + status + b"\r\ncontent-type: text/plain; charset=utf-8\r\nconnection: close\r\n"
        b"content-length: " + str(len(message)).encode() + b"\r\n\r\n" + message
    )


class _HeadTooLarge(Exception):
    pass


# What an offer to switch protocols adds to a request's head; without them it is a plain request.
_OFFER_HEADERS = {b"upgrade", b"http2-settings"}


class _RequestParser(httptools.HttpRequestParser):
    """httptools' request parser that hands an offer to switch protocols, which the protocol does not
    take, back to the protocol (httptools raises it where the request's body begins)."""

    def __init__(self, protocol: "GuardedHttpToolsProtocol"):
        super().__init__(protocol)
        self._protocol = protocol
        try:  # as uvicorn sets up its own parser: answer the first of pipelined requests sent with a close
            self.set_dangerous_leniencies(lenient_data_after_close=True)
        except AttributeError:  # httptools < 0.6.3
            pass

    def feed_data(self, data: bytes) -> None:
        parser = self
        while True:  # a loop, not a call within a call: a read may hold any number of such requests
            try:
                return httptools.HttpRequestParser.feed_data(parser, data)
            except httptools.HttpParserUpgrade as upgrade:
                if not self._protocol._serves_as_http1():
                    raise  # a WebSocket, or a CONNECT: uvicorn's own handling
                parser, data = self._protocol._go_on_as_http1(data[upgrade.args[0]:])


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    max_head_bytes = 64 * 1024
    head_timeout_s = 10.0
    body_timeout_s = 30.0

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self.parser = _RequestParser(self)
        self._replaying = False  # the head of a request already started is being parsed again
        self._replayed = None  # the last request whose head was parsed again (at most once each)
        self._head_bytes = self._raw_head_bytes = 0
        self._answered_early = False
        self._in_head = False  # a request's head has begun and is not complete
        self._in_body = False  # its head is complete, its body is not
        self._timer = None
        self._arm(self.head_timeout_s, b"the request head did not arrive in time")  # a silent client

    def connection_lost(self, exc) -> None:
        self._cancel()
        super().connection_lost(exc)

    # --- the time limits -----------------------------------------------------------------------

    def data_received(self, data: bytes) -> None:
        if self._in_head:
            # httptools hands over a header only once it is whole, so a head that keeps coming is
            # counted here, up to where it ends if it ends in this read.
            end = data.find(b"\r\n\r\n")
            self._raw_head_bytes += len(data) if end < 0 else end + 4
            if self._raw_head_bytes > self.max_head_bytes:
                self._head_too_large()
                return
        super().data_received(data)
        if self._timer is None and not self.transport.is_closing():
            if self._in_head:
                self._arm(self.head_timeout_s, b"the request head did not arrive in time")
            elif self._in_body:
                self._arm(self.body_timeout_s, b"the request body did not arrive in time")

    def _arm(self, seconds: float, message: bytes) -> None:
        self._cancel()
        self._timer = self.loop.call_later(seconds, self._timed_out, message)

    def _cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _timed_out(self, message: bytes) -> None:
        self._timer = None
        if self._in_head or self._in_body or self.cycle is None:
            self._refuse(b"408 Request Timeout", message)
            if self.cycle is not None and not self.cycle.response_complete:
                self.cycle.disconnected = True  # the route waiting for the body stops waiting
                self.cycle.message_event.set()

    def on_headers_complete(self) -> None:
        self._in_head, self._in_body = False, True
        self._cancel()
        if self._replaying:  # its request is already under way; only its body is still to come
            self._replaying = False
            self.scope = self.cycle.scope
            return
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        self._in_body = False
        self._cancel()
        super().on_message_complete()

    # --- offers to switch protocols ------------------------------------------------------------

    def _serves_as_http1(self) -> bool:
        """Whether the request whose offer to switch protocols the parser just met is served as HTTP/1.1."""
        return self.cycle is not self._replayed and self.scope["method"] != "CONNECT" and not self._should_upgrade()

    def _go_on_as_http1(self, rest: bytes) -> tuple["_RequestParser", bytes]:
        """A new parser, and what it is to read: the request's head again without the offer, then
        ``rest`` (its body and what follows), which go into the request already started."""
        lines = [b"%s %s HTTP/%s" % (self.scope["method"].encode(), self.url, self.parser.get_http_version().encode())]
        for name, value in self.headers:  # uvicorn keeps names lower-cased
            if name == b"connection":
                value = b",".join(t for t in value.split(b",") if t.strip().lower() not in _OFFER_HEADERS)
                if not value.strip():
                    continue
            if name not in _OFFER_HEADERS:
                lines.append(name + b": " + value)
        self.cycle.more_body = True  # the first parser ended the request at its head
        self.cycle.message_event.clear()
        self.parser = _RequestParser(self)
        self._replaying, self._replayed = True, self.cycle
        return self.parser, b"\r\n".join(lines) + b"\r\n\r\n" + rest

    # --- the size limit ------------------------------------------------------------------------

    def on_message_begin(self) -> None:
        self._head_bytes = self._raw_head_bytes = 0
        self._in_head = True
        self._cancel()  # the silent-client timer: this one has spoken
        super().on_message_begin()

    def _count(self, n: int) -> None:
        """URL and header bytes as the parser hands them over (two counts, each at most the head's
        size: this one, and the raw bytes of a head that spans reads, in ``data_received``)."""
        self._head_bytes += n
        if self._head_bytes > self.max_head_bytes:
            self._head_too_large()
            raise _HeadTooLarge()  # stops the parser; data_received then ends the connection

    def _head_too_large(self) -> None:
        self._refuse(b"431 Request Header Fields Too Large",
                     f"the request line and headers are over {self.max_head_bytes} bytes".encode())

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


def guarded_protocol(max_head_bytes: int, head_timeout_s: float, body_timeout_s: float) -> type[GuardedHttpToolsProtocol]:
    """The protocol class for ``uvicorn.Config(http=...)`` with these limits."""
    return type(
        "GuardedHttpToolsProtocol",
        (GuardedHttpToolsProtocol,),
        {"max_head_bytes": max_head_bytes, "head_timeout_s": head_timeout_s, "body_timeout_s": body_timeout_s},
    )
