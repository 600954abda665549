"""Early refusal for HTTP (see ``server.admission``): 503 ``overloaded`` before the body is read."""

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
        if not self.admission.enter():
            error = Overloaded(self.service.executor.retry_after_s)
            self.service.record_failure(error, "http", time.monotonic())
            info = request_context.current()
            if info is not None:
                info.code = "overloaded"
            await error_response(error)(scope, receive, send)
            return
        try:
            await self.app(scope, receive, send)
        finally:
            self.admission.leave()
