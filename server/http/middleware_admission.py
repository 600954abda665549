"""Early refusal for HTTP inference routes (see ``server.admission``).

- Executor full: 503 ``overloaded`` at once, before the body is read.
- Too many requests in progress: decided when the body has arrived (so that a client sending its
  body slowly holds no slot that others need), before it is parsed. The refusal is raised from
  ``receive``, so the route answers it like any error of reading its body: 503 ``overloaded``.

(A body that does not arrive in time is the protocol's business: ``server.http.protocol``.)
"""

from __future__ import annotations

import time

from server import admission, request_context
from server.errors import Overloaded
from server.http.wire import error_response


class AdmissionMiddleware:
    def __init__(self, app, *, service, admission: admission.Admission):
        self.app = app
        self.service = service
        self.admission = admission

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not admission.is_inference_path(scope["method"], scope["path"]):
            await self.app(scope, receive, send)
            return
        executor = self.service.executor
        if admission.saturated(executor):
            await self._refuse(Overloaded(executor.retry_after_s), scope, receive, send)
            return
        gate = self.admission
        entered = False

        async def receive_then_admit():
            nonlocal entered
            message = await receive()
            if not entered and message["type"] == "http.request" and not message.get("more_body", False):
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
        info = request_context.current()
        arrived = info.started if info is not None else time.monotonic()
        self.service.record_failure(error, "http", arrived)
        if info is not None:
            info.code = "overloaded"
        await error_response(error)(scope, receive, send)
        self.service.metrics.refusal_duration.labels("http").observe(time.monotonic() - arrived)
