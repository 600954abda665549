"""Early refusal for HTTP inference routes (see ``server.admission``), and a time limit on their bodies.

- Executor full: 503 ``overloaded`` at once, before the body is read.
- Too many requests in progress: decided when the body has arrived (so that a client sending its
  body slowly holds no slot that others need), before it is parsed. The refusal is raised from
  ``receive``, so the route answers it like any error of reading its body: 503 ``overloaded``.
- A body that has not arrived ``http_body_timeout_s`` after the head is a 400: the connection
  goes back to its client instead of staying held by a stalled one.
"""

from __future__ import annotations

import asyncio
import sys
import time

from server import admission, request_context
from server.errors import Overloaded
from server.http.wire import error_response
from server.validation import MalformedBody

if sys.version_info >= (3, 11):
    _timeout_at = asyncio.timeout_at  # a timer handle, no task per call
else:  # pragma: no cover
    _timeout_at = None


class AdmissionMiddleware:
    def __init__(self, app, *, service, admission: admission.Admission, body_timeout_s: float = 30.0):
        self.app = app
        self.service = service
        self.admission = admission
        self.body_timeout_s = body_timeout_s

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not admission.is_inference_path(scope["method"], scope["path"]):
            await self.app(scope, receive, send)
            return
        executor = self.service.executor
        if admission.saturated(executor):
            await self._refuse(Overloaded(executor.retry_after_s), scope, receive, send)
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.body_timeout_s
        entered = False
        gate, timeout = self.admission, self.body_timeout_s

        async def receive_then_admit():
            nonlocal entered
            if entered:
                return await receive()
            try:
                if _timeout_at is not None:
                    async with _timeout_at(deadline):
                        message = await receive()
                else:  # pragma: no cover
                    message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                raise MalformedBody("body", f"did not arrive within {timeout:g} s") from None
            if message["type"] == "http.request" and not message.get("more_body", False):
                if not gate.enter():
                    raise Overloaded(executor.retry_after_s)
                entered = True
            return message

        try:
            await self.app(scope, receive_then_admit, send)
        finally:
            if entered:
                gate.leave()

    async def _refuse(self, error: Overloaded, scope, receive, send) -> None:
        self.service.record_failure(error, "http", time.monotonic())
        info = request_context.current()
        if info is not None:
            info.code = "overloaded"
        await error_response(error)(scope, receive, send)
