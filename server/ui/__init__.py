"""The browser page at `/ui`: replays an episode and draws live forecasts per candidate."""

from server.ui.router import include_ui

__all__ = ["include_ui"]
