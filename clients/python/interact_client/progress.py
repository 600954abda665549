"""A one-line progress bar on stderr: enough for a replay, without another dependency."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress(total, "replay") as bar: bar.update(n, note="...")`; silent when disabled."""

    def __init__(self, total: int, label: str = "", *, enabled: bool | None = None, stream=None, width: int = 30):
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.width = width
        self.done = 0
        self.started = time.monotonic()
        self._last_draw = 0.0

    def update(self, done: int, note: str = "", force: bool = False) -> None:
        self.done = min(int(done), self.total)
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last_draw < 0.1 and self.done < self.total):
            return
        self._last_draw = now
        filled = int(self.width * self.done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        text = f"\r{self.label} [{bar}] {100 * self.done / self.total:5.1f}% {self.done}/{self.total} " \
               f"{now - self.started:5.1f}s {note}"
        self.stream.write(text.ljust(100)[:160])
        self.stream.flush()

    def __enter__(self) -> "Progress":
        self.update(0, force=True)
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.update(self.done, force=True)
            self.stream.write("\n")
            self.stream.flush()
