"""InteRACT: action-conditioned human motion forecasting (the training side, uses torch)."""

__version__ = "0.1.0"
