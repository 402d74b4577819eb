"""The bridge daemon: Zenoh in, :class:`~.core.BridgeCore` (the real arbiter), Zenoh out.

Zenoh calls the subscribers' callbacks on its own threads; each hands the raw bytes to the
core, which processes them on that thread when the arbiter is free (docs/bridge.md, and
:mod:`.core` for the threading). One worker thread ticks when no observation comes, picks up
what arrived while the arbiter was busy, and publishes the status.

What is published and subscribed where, and in which format, is the :class:`Transport`'s:
:class:`JsonTransport` (the ``[keys]``, wire format v1) unless the config's ``[ros2]``
section is enabled, which loads the ``ros2`` transport plug-in (entry point group
``rta_sdk.bridge_transports``, extra ``ros2``: ROS 2 messages over rmw_zenoh,
docs/ros2.md). The records key, the status key and queryable and the liveliness token
``keys.liveliness`` are the bridge's own, whatever the transport.
"""

from __future__ import annotations

import gc
import json
import re
import signal
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol

from rta_sdk import (
    ConfigError,
    FeatureSchema,
    MissingExtraError,
    RtaConfig,
    RtaError,
    config_from_mapping,
    load_config,
)
from rta_sdk.adapters import ModelSet, RecordWriter, read_toml

from .codec import JsonWire, WireFormat
from .config import TRANSPORTS_GROUP, BridgeConfig, exposed_endpoints
from .core import LOCK, OBSERVATION, BridgeCore
from .wire import encode

# a controller id is one chunk of a key expression
_ID = re.compile(r"[A-Za-z0-9_\-]{1,64}")


class BridgeError(RtaError):
    """The bridge cannot start (cannot listen, cannot connect, bad zenoh config)."""


class _Publish:
    """A file-like sink for the record writer: each decision record line is published on
    the records key and, when a file is given, appended to it."""

    def __init__(self, pub: Any, file: IO[str] | None = None) -> None:
        self._pub = pub
        self._file = file
        self.failed = 0

    def write(self, text: str) -> int:
        if self._file is not None:
            self._file.write(text)
        for line in text.splitlines():
            if line:
                try:
                    self._pub.put(line.encode())
                except Exception:  # a closed session must not lose the file's copy
                    self.failed += 1
        return len(text)

    def flush(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()


def zenoh_config(cfg: BridgeConfig) -> Any:
    import zenoh

    z = cfg.zenoh
    try:
        if z.config_file:
            p = Path(z.config_file)
            p = p if p.is_absolute() else Path(cfg.base_dir) / p
            # ${CONFIG_DIR} in the JSON5 file stands for its own folder (certificates,
            # credential dictionaries next to it)
            text = p.read_text(encoding="utf-8").replace("${CONFIG_DIR}", str(p.parent.resolve()))
            c = zenoh.Config.from_json5(text)
        else:
            c = zenoh.Config()
        c.insert_json5("mode", json.dumps(z.mode))
        c.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
        if z.listen:
            c.insert_json5("listen/endpoints", json.dumps(z.listen))
        if z.connect:
            c.insert_json5("connect/endpoints", json.dumps(z.connect))
    except Exception as exc:
        raise BridgeError(f"zenoh configuration rejected: {exc}") from exc
    return c


def offer_sample(core: BridgeCore, name: str, sample: Any, max_bytes: int,
                 offer: Callable[[bytes], None], what: str | None = None) -> None:
    """A Zenoh sample to ``offer``: a payload over ``max_bytes`` is counted as oversized and
    never copied out of the transport; nothing raises into zenoh (counted in ``errors``)."""
    try:
        payload = sample.payload
        n = len(payload)
        if n > max_bytes:
            core.offer_oversized(name, n)
            return
        offer(payload.to_bytes())
    except Exception as exc:  # policy: a callback never raises into zenoh
        core.errors.append(f"{what or name} callback: {type(exc).__name__}: {exc}"[:250])


class Transport(Protocol):
    """Where and how the bridge's inputs and its output travel. ``open_output`` comes first
    (the core needs the output), ``open_inputs`` once the core exists; ``close`` undeclares
    everything the transport declared and never raises."""

    @property
    def wire(self) -> WireFormat: ...

    def open_output(self, session: Any) -> Callable[[bytes], None]: ...

    def open_inputs(self, session: Any, core: BridgeCore) -> None: ...

    def publish_status(self, status: Mapping[str, Any]) -> None: ...

    def describe(self) -> str: ...

    def close(self) -> None: ...


class JsonTransport:
    """Wire format v1 on the ``[keys]`` (docs/bridge.md)."""

    def __init__(self, cfg: BridgeConfig, controllers: Sequence[str]) -> None:
        self.cfg = cfg
        self.controllers = list(controllers)
        self.wire: WireFormat = JsonWire(cfg)
        self._entities: list[Any] = []

    def open_output(self, session: Any) -> Callable[[bytes], None]:
        import zenoh

        out = session.declare_publisher(
            self.cfg.keys.output,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._entities.append(out)
        put: Callable[[bytes], None] = out.put
        return put

    def open_inputs(self, session: Any, core: BridgeCore) -> None:
        k = self.cfg.keys
        max_bytes = self.cfg.limits.max_payload_bytes

        def on_obs(sample: Any) -> None:
            offer_sample(core, OBSERVATION, sample, max_bytes, core.offer_observation)

        prefix = k.command_prefix.rstrip("/") + "/"
        known = {f"{prefix}{c}/command": c for c in self.controllers}

        def on_cmd(sample: Any) -> None:
            try:
                key = str(sample.key_expr)
            except Exception as exc:  # policy: a callback never raises into zenoh
                core.errors.append(f"command callback: {type(exc).__name__}: {exc}"[:250])
                return
            c = known.get(key)
            if c is None:
                core.offer_unknown(key)
                return
            offer_sample(core, c, sample, max_bytes, lambda b: core.offer_command(c, b),
                         what="command")

        self._entities.append(session.declare_subscriber(k.observation, on_obs))
        # one subscription for the whole prefix: commands of every controller, and anything
        # else published there is counted as an unknown key rather than silently unseen
        self._entities.append(session.declare_subscriber(f"{prefix}**", on_cmd))

    def publish_status(self, status: Mapping[str, Any]) -> None:
        return None  # the bridge's JSON status is this transport's status

    def describe(self) -> str:
        return f"output {self.cfg.keys.output}"

    def close(self) -> None:
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # a session already closed: nothing left to undeclare
                continue
        self._entities.clear()


def make_transport(cfg: BridgeConfig, controllers: Sequence[str]) -> Transport:
    """JSON on the ``[keys]``, or the transport plug-in whose section says ``enabled =
    true`` (a top-level table named like the plug-in: ``[ros2]``). Every plug-in with a
    section reads it, enabled or not (a typo there is never silently ignored), and returns
    None when disabled; at most one may be enabled."""
    chosen: list[Transport] = []
    for name, section in sorted(cfg.transports.items()):
        if not section.get("enabled", False) and not _loadable(name):
            continue  # a disabled section of a plug-in whose extra is not installed
        factory = _plugin(name)
        # the plug-in checks its section (ConfigError) and returns None when disabled
        t: Transport | None = factory(cfg, controllers)
        if t is not None:
            chosen.append(t)
    if len(chosen) > 1:
        raise BridgeError(
            f"more than one transport enabled: {sorted(cfg.transports)}; enable one")
    return chosen[0] if chosen else JsonTransport(cfg, controllers)


def _loadable(name: str) -> bool:
    try:
        _plugin(name)
    except (MissingExtraError, BridgeError):
        return False
    return True


def _plugin(name: str) -> Callable[..., Any]:
    from importlib import metadata

    for ep in metadata.entry_points(group=TRANSPORTS_GROUP):
        if ep.name == name:
            try:
                factory: Callable[..., Any] = ep.load()
            except MissingExtraError:
                raise
            except ImportError as exc:
                raise MissingExtraError(str(exc.name or exc), name) from exc
            return factory
    raise BridgeError(
        f"[{name}] is enabled but no '{name}' transport is installed: pip install 'rta-sdk[{name}]'"
    )


def load_arbiter_config(cfg: BridgeConfig) -> RtaConfig:
    """The arbiter config of ``[arbiter] config``, validated against the bridge's schema."""
    if not cfg.arbiter.config:
        return load_config(None, load_schema(cfg, ""))
    p = Path(cfg.arbiter.config)
    p = p if p.is_absolute() else Path(cfg.base_dir) / p
    if cfg.arbiter.schema != "model-set":
        return load_config(p)
    data = read_toml(p)
    sur = data.get("surrogate", {})
    sur = sur if isinstance(sur, dict) else {}
    model_set = sur.get("model_set", "")
    models_dir = sur.get("models_dir", "")
    if not isinstance(model_set, str) or not isinstance(models_dir, str):
        raise ConfigError([f"{p}: surrogate.model_set and surrogate.models_dir: strings"])
    return config_from_mapping(data, load_schema(cfg, model_set, models_dir))


def load_schema(
    cfg: BridgeConfig, model_set: str, models_dir: str = ""
) -> FeatureSchema | None:
    """The arbiter's feature schema: None (the default) or, with ``[arbiter] schema =
    "model-set"``, the one in the manifest of the arbiter config's ``surrogate.model_set``."""
    if cfg.arbiter.schema != "model-set":
        return None
    try:
        return ModelSet.locate(models_dir or None, model_set).feature_schema()
    except RtaError as exc:
        raise BridgeError(
            f"[arbiter] schema = 'model-set': no feature schema in the surrogate entry of "
            f"model set {model_set!r} ({exc})"
        ) from exc


class Bridge:
    """The daemon: ``open()``, ``run()`` until ``stop`` is set, ``close()``; or a context
    manager around ``open``/``close`` with ``start()`` running the worker in a thread."""

    def __init__(self, cfg: BridgeConfig, arbiter_cfg: RtaConfig | None = None) -> None:
        self.cfg = cfg
        self._base_cfg = arbiter_cfg if arbiter_cfg is not None else load_arbiter_config(cfg)
        bad = [c.id for c in self._base_cfg.controllers if not _ID.fullmatch(c.id)]
        if bad:
            raise BridgeError(
                f"controller ids {bad} cannot be key chunks: use 1-64 of A-Z a-z 0-9 _ -"
            )
        self.controllers = [c.id for c in self._base_cfg.controllers]
        sur = self._base_cfg.surrogate
        self.schema = load_schema(cfg, sur.model_set, sur.models_dir)
        self.transport = make_transport(cfg, self.controllers)
        self.stop = threading.Event()
        self._wake = threading.Event()
        self._session: Any = None
        self._entities: list[Any] = []
        self._token: Any = None
        self._file: IO[str] | None = None
        self._records: RecordWriter | None = None
        self._sink: _Publish | None = None
        self._thread: threading.Thread | None = None
        self.core: BridgeCore | None = None

    # -- zenoh side --------------------------------------------------------------------
    def open(self) -> None:
        import zenoh

        k = self.cfg.keys
        try:
            self._session = zenoh.open(zenoh_config(self.cfg))
        except BridgeError:
            raise
        except Exception as exc:
            z = self.cfg.zenoh
            where = f"listen on {z.listen}" if z.listen else ""
            if z.connect:
                where += f" connect to {z.connect}"
            raise BridgeError(f"cannot open the zenoh session ({where.strip()}): {exc}") from exc
        s = self._session
        output = self.transport.open_output(s)
        self._status_pub = s.declare_publisher(k.status, encoding=zenoh.Encoding.APPLICATION_JSON)
        rec_pub = s.declare_publisher(k.records, encoding=zenoh.Encoding.APPLICATION_JSON)
        self._entities += [self._status_pub, rec_pub]
        if self.cfg.arbiter.records_path:
            p = Path(self.cfg.arbiter.records_path)
            p = p if p.is_absolute() else Path(self.cfg.base_dir) / p
            try:
                self._file = open(p, "a", encoding="utf-8")
            except OSError as exc:
                raise BridgeError(f"{p}: cannot open the records file ({exc})") from exc
        self._sink = _Publish(rec_pub, self._file)
        self._records = RecordWriter(self._sink)  # type: ignore[arg-type]
        decisions = None
        if k.decisions:
            dec_pub = s.declare_publisher(
                k.decisions,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._entities.append(dec_pub)
            decisions = dec_pub.put
        core = BridgeCore(
            self.cfg,
            self._base_cfg,
            output,
            records=self._records,
            wire=self.transport.wire,
            schema=self.schema,
            decisions=decisions,
        )
        core.wake = self._wake.set
        self.core = core
        self.transport.open_inputs(s, core)
        if self.cfg.lock.key:
            # the lock is a plain Zenoh key (rta.lock v1, JSON) with either transport: the
            # e-stop reaches the bridge whatever carries the commands
            self._entities.append(s.declare_subscriber(self.cfg.lock.key, self._on_lock))
        self._entities.append(s.declare_queryable(k.status, self._on_query))
        self._token = s.liveliness().declare_token(k.liveliness)

    def _on_lock(self, sample: Any) -> None:
        core = self.core
        if core is None:
            return
        offer_sample(core, LOCK, sample, self.cfg.limits.max_payload_bytes, core.offer_lock)

    def _on_query(self, query: Any) -> None:
        try:
            query.reply(self.cfg.keys.status, self.status_bytes())
        except Exception:  # a query that went away; nothing to answer
            return

    def status(self) -> dict[str, Any] | None:
        core = self.core
        if core is None:
            return None
        st = core.status()
        sink = self._sink
        st["records_publish_failed"] = sink.failed if sink is not None else 0
        return st

    def status_bytes(self, st: Mapping[str, Any] | None = None) -> bytes:
        st = self.status() if st is None else st
        if st is None:
            return encode({"controller": None, "reason": "not-started"})
        return json.dumps(st, separators=(",", ":")).encode()

    # -- the worker --------------------------------------------------------------------
    def run(self) -> None:
        """Tick, pick up what arrived while the arbiter was busy, publish the status."""
        core = self.core
        if core is None:
            raise BridgeError("Bridge.run() before open()")
        clock = core.clock
        status_period = int(1e9 / self.cfg.limits.status_hz)
        next_status = clock.now_ns()
        while not self.stop.is_set():
            try:
                wait_ns = core.service()
                now = clock.now_ns()
                if now >= next_status:
                    st = self.status()
                    self._status_pub.put(self.status_bytes(st))
                    if st is not None:
                        self.transport.publish_status(st)
                    next_status = now + status_period
                wait_ns = min(wait_ns, max(0, next_status - now))
            except Exception as exc:  # policy: the worker never dies; counted in the status
                core.errors.append(f"worker: {type(exc).__name__}: {str(exc)[:200]}")
                wait_ns = 1_000_000
            self._wake.wait(timeout=wait_ns / 1e9)
            self._wake.clear()

    def request_stop(self) -> None:
        self.stop.set()
        self._wake.set()

    def start(self) -> None:
        """Run the worker in a thread (for embedding and tests)."""
        self._thread = threading.Thread(target=self.run, name="rta-bridge", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the worker, flush and close the records, close the session. Idempotent."""
        self.stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        if self.core is not None:
            self.core.close()  # waits for a step in progress; later messages are ignored
        if self._records is not None:
            self._records.close()  # before its file: nothing is left to flush at exit
        if self._file is not None:
            self._file.close()
            self._file = None
        try:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            self.transport.close()
            for e in reversed(self._entities):
                e.undeclare()
            self._entities.clear()
        finally:
            if self._session is not None:
                self._session.close()
                self._session = None

    def __enter__(self) -> Bridge:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def run_daemon(cfg: BridgeConfig) -> int:
    try:
        b = Bridge(cfg)
    except RtaError as exc:
        print(f"rta bridge: {exc}", file=sys.stderr)
        return 2
    try:
        b.open()
    except BridgeError as exc:
        print(f"rta bridge: {exc}", file=sys.stderr)
        b.close()
        return 2

    def stop(signum: int, frame: Any) -> None:
        b.request_stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    # the daemon's own process: everything loaded so far (models, config, the arbiter) lives
    # as long as it does; frozen, the cyclic collector no longer walks it, which takes the
    # occasional full collection (milliseconds) off the hot path's tail latency
    gc.collect()
    gc.freeze()
    z = cfg.zenoh
    open_ = exposed_endpoints(cfg)
    if open_ and not z.config_file:  # allowed only by zenoh.allow_open_network = true
        print(
            f"rta bridge: WARNING: listening on {', '.join(open_)} WITHOUT access control or "
            "authentication (zenoh.allow_open_network = true): anyone who can reach it can "
            "publish observations and commands",
            file=sys.stderr,
            flush=True,
        )
    print(
        f"rta bridge: {z.mode} on {z.listen or z.connect}; controllers {b.controllers}; "
        f"{b.transport.describe()}",
        flush=True,
    )
    try:
        b.run()
    finally:
        b.close()
    print("rta bridge: stopped, records flushed", flush=True)
    return 0
