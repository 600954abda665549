"""Server settings: one plain dataclass, filled from defaults, then environment variables, then CLI flags.

Every setting has an ``INTERACT_*`` environment variable and a ``--flag`` (the field name with dashes).
Flags win over the environment, the environment over the defaults, so a container can be configured
by its environment and a developer can still override one thing on the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Mapping, Sequence

REPO_ROOT = Path(__file__).resolve().parents[1]
ENV_PREFIX = "INTERACT_"


# Every setting in one group: ``--help`` lists them so, and the README's settings table follows it.
GROUPS = {
    "server": (
        "http_host", "http_port", "grpc_host", "grpc_port", "processes", "workers", "ort_intra_threads",
        "ort_inter_threads", "batch_max_rows", "batch_max_delay_us", "inline_when_alone", "gc_threshold",
        "warmup_runs", "warmup_delay_s", "shutdown_grace_s", "robot", "robot_base_pose", "robot_paths",
    ),
    "limits": (
        "max_candidates", "max_batch", "max_queue", "max_inflight", "max_streams", "stream_max_gap_s",
        "max_body_bytes", "max_coordinate_m", "default_deadline_ms", "retry_after_s", "grpc_max_receive_bytes",
        "grpc_max_concurrent_rpcs", "http_max_header_bytes", "http_header_timeout_s", "http_body_timeout_s",
        "http_max_concurrency",
    ),
    "model store": ("model_store", "default_model", "model_control", "model_poll_s"),
    "security": (
        "auth_tokens", "auth_token_file", "auth_open_paths", "auth_open_grpc", "tls_cert_file", "tls_key_file",
        "tls_client_ca",
    ),
    "telemetry": ("log_level", "access_log", "log_format", "otel", "stats_window_s", "stats_window_requests"),
}  # fmt: skip


def _parse_pose(text: str) -> tuple[float, ...] | None:
    """A pose "x,y,z,qx,qy,qz,qw" (quaternion xyzw), or "" / "none" for the world origin."""
    text = text.strip()
    if text.lower() in ("", "none", "identity"):
        return None
    values = tuple(float(v) for v in text.replace(" ", ",").split(",") if v)
    if len(values) != 7:
        raise ValueError(f"a pose needs 7 numbers x,y,z,qx,qy,qz,qw, got {len(values)}")
    return values


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"not a boolean: {text!r}")


@dataclass
class Settings:
    """Everything the runtime can be told. Field docs are the ``--help`` text."""

    http_host: str = field(default="127.0.0.1", metadata={"help": "address the HTTP server binds"})
    http_port: int = field(default=8000, metadata={"help": "HTTP port (0: any free port)"})
    grpc_port: int = field(default=50051, metadata={"help": "gRPC port (0: any free port)"})
    grpc_host: str = field(default="127.0.0.1", metadata={"help": "address the gRPC server binds"})
    max_streams: int = field(default=64, metadata={"help": "most open gRPC forecast streams; more are refused"})
    stream_max_gap_s: float = field(
        default=0.5, metadata={"help": "a longer gap between a stream's observations resets its history"}
    )
    model_store: Path = field(default=REPO_ROOT / "model_store", metadata={"help": "model store root"})
    default_model: str = field(default="interact", metadata={"help": "model used when a request names none"})
    max_candidates: int = field(default=256, metadata={"help": "most candidates one request may carry"})
    max_batch: int = field(default=64, metadata={"help": "largest batch of one KServe infer request"})
    max_queue: int = field(
        default=32, metadata={"help": "requests that may wait for a worker; more are refused at once"}
    )
    processes: int = field(
        default=1,
        metadata={
            "help": "server processes sharing the HTTP and gRPC ports, each with its own event loop, executor "
            "and model sessions (0: one per CPU core); limits such as max_queue and max_streams are per process"
        },
    )
    workers: int = field(default=1, metadata={"help": "inference threads (concurrent ORT runs)"})
    ort_intra_threads: int = field(default=1, metadata={"help": "ONNX Runtime intra-op threads per session"})
    ort_inter_threads: int = field(default=1, metadata={"help": "ONNX Runtime inter-op threads per session"})
    batch_max_rows: int = field(
        default=16, metadata={"help": "most requests (batch rows) joined into one ONNX Runtime call; 1: no batching"}
    )
    batch_max_delay_us: float = field(
        default=0.0,
        metadata={"help": "how long a worker waits for more requests to join its batch, microseconds (0: none)"},
    )
    inline_when_alone: bool = field(
        default=True,
        metadata={
            "help": "an HTTP request alone in the process (no other request or stream in progress) computes on "
            "the event loop's thread, skipping the hand-off to an inference thread"
        },
    )
    gc_threshold: int = field(
        default=10_000,
        metadata={
            "help": "container objects made (net of those freed) before Python's garbage collector runs a "
            "collection; Python's own default is 700 (0: no automatic collection)"
        },
    )
    max_body_bytes: int = field(default=4 * 1024 * 1024, metadata={"help": "largest request body accepted"})
    max_coordinate_m: float = field(
        default=100.0, metadata={"help": "coordinates farther than this from the origin are refused"}
    )
    default_deadline_ms: float | None = field(
        default=None, metadata={"help": "deadline for requests that set none (none: no deadline)"}
    )
    retry_after_s: float = field(default=0.05, metadata={"help": "back-off suggested to refused clients"})
    warmup_runs: int = field(default=3, metadata={"help": "warm-up runs per session at K=1 and K=max"})
    warmup_delay_s: float = field(
        default=0.0, metadata={"help": "extra wait before reporting ready (for probes and tests)"}
    )
    robot: str = field(
        default="fr3",
        metadata={"help": "arm for joint and pose inputs when a request names none: a robot description's name "
                  "(bundled: fr3, panda; GET /v1/robots lists them)"},
    )
    robot_base_pose: tuple[float, ...] | None = field(
        default=None,
        metadata={"help": "robot base in the world, x,y,z,qx,qy,qz,qw (default: world origin)"},
    )
    robot_paths: str = field(
        default="",
        metadata={"help": "more robot description folders, comma-separated: each a description (robot.json and "
                  "its URDF) or a folder of them; a name already known is replaced"},
    )
    stats_window_s: float = field(default=60.0, metadata={"help": "sliding window of /v1/stats"})
    stats_window_requests: int = field(default=10000, metadata={"help": "most samples kept per window"})
    shutdown_grace_s: float = field(default=10.0, metadata={"help": "time to finish in-flight work on SIGTERM"})
    log_level: str = field(default="info", metadata={"help": "logging level"})
    access_log: bool = field(default=False, metadata={"help": "log every request (HTTP and gRPC), one line each"})
    log_format: str = field(default="text", metadata={"help": "log lines as text or json (one object per line)"})
    # --- access ------------------------------------------------------------------------------------
    auth_tokens: str = field(
        default="",
        repr=False,
        metadata={"help": "bearer tokens, comma-separated (empty and no token file: no authentication)", "secret": True},
    )
    auth_token_file: Path | None = field(
        default=None, metadata={"help": "file of bearer tokens, one per line (# comments); re-read when it changes"}
    )
    auth_open_paths: str = field(
        default="/v2/health/*,/metrics",
        metadata={"help": "HTTP paths served without a token, comma-separated globs"},
    )
    auth_open_grpc: str = field(
        default="grpc.health.v1.Health",
        metadata={"help": "gRPC services served without a token, comma-separated full names"},
    )
    tls_cert_file: Path | None = field(default=None, metadata={"help": "PEM certificate chain: serve HTTPS and gRPC TLS"})
    tls_key_file: Path | None = field(default=None, metadata={"help": "PEM private key of tls_cert_file"})
    tls_client_ca: Path | None = field(
        default=None, metadata={"help": "PEM CA bundle: require client certificates signed by it (mTLS)"}
    )
    # --- limits ------------------------------------------------------------------------------------
    grpc_max_receive_bytes: int | None = field(
        default=None, metadata={"help": "largest gRPC message accepted (none: max_body_bytes)"}
    )
    max_inflight: int | None = field(
        default=None,
        metadata={
            "help": "inference requests in progress (received, and being parsed, queued, computed or answered) "
            "over HTTP and gRPC together; more are refused at once (none: workers + max_queue)"
        },
    )
    grpc_max_concurrent_rpcs: int | None = field(
        default=None,
        metadata={
            "help": "gRPC calls open at once, streams included; more are refused by gRPC itself, before any "
            "work (none: max_streams + max_inflight + 16)"
        },
    )
    http_max_header_bytes: int = field(
        default=64 * 1024, metadata={"help": "largest HTTP request line plus headers; more get 431"}
    )
    http_header_timeout_s: float = field(
        default=10.0, metadata={"help": "time a client has to send a request's head; then 408 and closed"}
    )
    http_body_timeout_s: float = field(
        default=30.0, metadata={"help": "time a client has to send a request's body after its head; then 408"}
    )
    http_max_concurrency: int | None = field(
        default=None, metadata={"help": "HTTP connections plus requests at once; more get 503 (none: no limit)"}
    )
    # --- models and tracing ------------------------------------------------------------------------
    model_control: str = field(
        default="none",
        metadata={"help": "model repository changes: none, explicit (load/unload calls) or poll (watch the store)"},
    )
    model_poll_s: float = field(default=5.0, metadata={"help": "how often model_control=poll looks at the store"})
    otel: bool = field(
        default=False,
        metadata={"help": "OpenTelemetry tracing (also on when OTEL_EXPORTER_OTLP_ENDPOINT is set)"},
    )

    @property
    def default_deadline_s(self) -> float | None:
        return None if self.default_deadline_ms is None else self.default_deadline_ms / 1000.0

    def validate(self) -> "Settings":
        """Refuse settings that cannot work, naming the setting."""
        positive = (
            "max_candidates",
            "max_batch",
            "workers",
            "ort_intra_threads",
            "ort_inter_threads",
            "max_body_bytes",
            "max_streams",
            "batch_max_rows",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("max_queue", "warmup_runs", "warmup_delay_s", "http_port", "grpc_port", "batch_max_delay_us",
                     "processes", "gc_threshold"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.stream_max_gap_s > 0:
            raise ValueError("stream_max_gap_s must be > 0")
        if self.max_coordinate_m <= 0:
            raise ValueError("max_coordinate_m must be > 0")
        if self.default_deadline_ms is not None and self.default_deadline_ms <= 0:
            raise ValueError("default_deadline_ms must be > 0")
        for name in ("grpc_max_receive_bytes", "grpc_max_concurrent_rpcs", "http_max_concurrency", "max_inflight"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1 or none, got {getattr(self, name)}")
        if self.log_format not in ("text", "json"):
            raise ValueError(f"log_format must be text or json, got {self.log_format!r}")
        if self.model_control not in ("none", "explicit", "poll"):
            raise ValueError(f"model_control must be none, explicit or poll, got {self.model_control!r}")
        if self.process_count > 1 and self.model_control == "explicit":
            raise ValueError(
                "model_control=explicit with processes > 1: a load or unload call would reach one process only; "
                "use model_control=poll (every process watches the store) or none"
            )
        if not self.model_poll_s > 0:
            raise ValueError("model_poll_s must be > 0")
        if self.http_max_header_bytes < 1024 or not self.http_header_timeout_s > 0 or not self.http_body_timeout_s > 0:
            raise ValueError("http_max_header_bytes must be >= 1024, http_header_timeout_s and http_body_timeout_s > 0")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together: give both or neither")
        if self.tls_client_ca is not None and self.tls_cert_file is None:
            raise ValueError("tls_client_ca needs tls_cert_file and tls_key_file (client certificates need TLS)")
        return self

    @property
    def process_count(self) -> int:
        """``processes``, with 0 resolved to the CPU cores this process may run on."""
        if self.processes:
            return self.processes
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

    @property
    def inflight_limit(self) -> int:
        # By default as many as the executor holds: when the event loop (parsing, answering) is the
        # bottleneck rather than inference, more in progress would only lengthen every wait.
        return self.workers + self.max_queue if self.max_inflight is None else self.max_inflight

    @property
    def grpc_concurrent_limit(self) -> int:
        if self.grpc_max_concurrent_rpcs is not None:
            return self.grpc_max_concurrent_rpcs
        return self.max_streams + self.inflight_limit + 16  # 16: health checks, metadata, listings

    @property
    def grpc_max_receive(self) -> int:
        return self.max_body_bytes if self.grpc_max_receive_bytes is None else self.grpc_max_receive_bytes

    # --- loading --------------------------------------------------------------------------------

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides) -> "Settings":
        """Defaults overridden by ``INTERACT_<FIELD>`` variables, then by ``overrides``."""
        environ = os.environ if environ is None else environ
        values = {}
        for f in fields(cls):
            key = ENV_PREFIX + f.name.upper()
            if key in environ:
                try:
                    values[f.name] = _convert(f, environ[key])
                except ValueError as error:
                    raise ValueError(f"{key}: {error}") from None
        values.update(overrides)
        return cls(**values).validate()

    @classmethod
    def from_args(cls, argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> "Settings":
        """Settings from the environment, then command-line flags (``--http-port 8001``)."""
        base = cls.from_env(environ)
        parser = argparse.ArgumentParser(
            prog="interact-server", description="InteRACT forecasting server (HTTP, and gRPC when enabled)"
        )
        aliases = {"http_host": ["--host"], "http_port": ["--port"]}
        sections = {}
        for group, names in GROUPS.items():
            sections.update(dict.fromkeys(names, parser.add_argument_group(group)))
        for f in fields(cls):
            flag = "--" + f.name.replace("_", "-")
            sections[f.name].add_argument(
                flag,
                *aliases.get(f.name, []),
                dest=f.name,
                default=argparse.SUPPRESS,
                type=lambda text, f=f: _convert(f, text),
                help=f"{f.metadata.get('help', '')} (env {ENV_PREFIX}{f.name.upper()}; now {_shown(base, f)})",
            )
        overrides = vars(parser.parse_args(argv))
        return dataclasses.replace(base, **overrides).validate()


def _shown(settings: Settings, f: dataclasses.Field) -> str:
    """A setting's current value for ``--help``; secrets only say whether they are set."""
    value = getattr(settings, f.name)
    if f.metadata.get("secret"):
        return "set" if value else "unset"
    return repr(value)


_PARSERS = {
    bool: _parse_bool,
    int: int,
    float: float,
    str: str,
    Path: lambda text: Path(text).expanduser(),
    tuple: _parse_pose,  # the only tuple setting is a pose; it reads "none" itself
}


@functools.cache
def _field_types() -> dict[str, tuple[type, bool]]:
    """Each setting's type, and whether "none" (or empty) means None, from its annotation."""
    out = {}
    for name, hint in typing.get_type_hints(Settings).items():
        arguments = typing.get_args(hint)
        optional = type(None) in arguments
        if optional:
            hint = next(a for a in arguments if a is not type(None))
        out[name] = (typing.get_origin(hint) or hint, optional)
    return out


def _convert(f: dataclasses.Field, text: str):
    """One setting from its text form, by the field's declared type."""
    kind, optional = _field_types()[f.name]
    if optional and kind is not tuple and text.strip().lower() in ("", "none"):
        return None
    return _PARSERS[kind](text)
