"""Sample CAN drives for each shipped signal map, so that ``rta replay`` runs on a fresh
machine (``rta replay sample:toyota_speed``; docs/can.md, "Try it").

The drives are synthetic, written with python-can's own log writer, and shipped gzipped in
``data/samples/``; :func:`write_samples` rebuilds them (``python -m
rta_sdk.integrations.can.samples``). What happens in each, so that a replay shows the arbiter
at work:

- ``toyota_speed``: 30 s accelerating to 40 km/h, holding it, slowing to 30 km/h from 24 s;
  the checksummed SPEED message (0xB4) falls silent from 12 s to 14 s (the speed input goes
  stale: the arbiter fails closed to the safety controller) and from 20 s to 22 s carries bad
  checksums (rejected and counted); once the car is below the handover speed (10 m/s) the
  arbiter hands back to the performant controller;
- ``honda_speed``: 30 s of a Honda drive (ENGINE_DATA 100 Hz, WHEEL_SPEEDS 50 Hz, CAR_SPEED
  10 Hz, both controllers' command frames, background traffic); the rear-left wheel speed
  reads 30 % low from 15 s to 18 s (the Kalman speed check's disagreement).

The same builders (:func:`toyota_drive`, :func:`honda_drive`) make the test suite's drives.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from importlib import resources
from pathlib import Path
from typing import Any

SAMPLES = ("toyota_speed", "honda_speed")
SAMPLE_PREFIX = "sample:"
T0 = 1_600_000_000.0


def _can() -> Any:
    from rta_sdk.adapters import require_extra

    return require_extra("can", "can")


# -- Toyota: SPEED (0xB4, DBC, checksummed) and two wheel-speed frames (0xB0 / 0xB2, raw) -------
def speed_frame(t: float, kmh: float, good: bool = True) -> Any:
    from .decode import toyota_checksum

    raw = round(kmh / 0.01)
    data = bytearray(8)
    data[5], data[6] = raw >> 8, raw & 0xFF
    data[4] = 0x34
    data[7] = toyota_checksum(0xB4, bytes(data)) if good else 0x00
    return _can().Message(timestamp=t, arbitration_id=0xB4, data=bytes(data),
                          is_extended_id=False)


def wheel_frame(t: float, fid: int, kmh: float) -> Any:
    raw = round(kmh / 0.01).to_bytes(2, "big")
    return _can().Message(timestamp=t, arbitration_id=fid, data=raw + raw + b"\x11\x00",
                          is_extended_id=False)


def toyota_drive(
    n: int = 400,
    t0: float = T0,
    stop_speed_at: float | None = None,
    bad_checksums: int = 0,
    kmh: Callable[[float], float] | None = None,
    silent: tuple[float, float] | None = None,
    bad: tuple[float, float] | None = None,
) -> list[Any]:
    """``n`` steps of 10 ms: SPEED and both wheel frames each step, an unmapped 0x7FF every
    tenth. ``kmh(t)`` (default: up to 40 km/h at 20 km/h/s); SPEED stops at ``stop_speed_at``
    [s] or is silent in ``silent`` = (from, to) [s]; its first ``bad_checksums`` frames, and
    those in ``bad`` = (from, to) [s], carry a wrong checksum."""
    msgs = []
    can = _can()
    for i in range(n):
        t = t0 + i * 0.01
        s = i * 0.01
        v = min(40.0, i * 0.2) if kmh is None else kmh(s)
        quiet = (stop_speed_at is not None and s >= stop_speed_at) or (
            silent is not None and silent[0] <= s < silent[1])
        if not quiet:
            good = i >= bad_checksums and not (bad is not None and bad[0] <= s < bad[1])
            msgs.append(speed_frame(t, v, good=good))
        msgs.append(wheel_frame(t + 0.001, 0xB0, v))
        msgs.append(wheel_frame(t + 0.002, 0xB2, v))
        if i % 10 == 0:
            msgs.append(can.Message(timestamp=t + 0.003, arbitration_id=0x7FF, data=b"\x01",
                                    is_extended_id=False))
    return msgs


# -- Honda: ENGINE_DATA 100 Hz, WHEEL_SPEEDS 50 Hz, CAR_SPEED 10 Hz (honda checksums) ----------
def honda_db() -> Any:
    from .dbc import load_dbc

    with resources.as_file(resources.files(__package__) / "data" / "honda_speed_fragment.dbc"
                           ) as p:
        return load_dbc(p)[0]


def honda_data(db: Any, name: str, values: dict[str, float], counter: int | None = None
               ) -> bytes:
    from .checks import honda_checksum

    msg = db.get_message_by_name(name)
    vals: dict[str, float] = {s.name: 0 for s in msg.signals}
    vals.update(values)
    if counter is not None:
        vals["COUNTER"] = counter
    data = bytearray(msg.encode(vals, scaling=True, strict=False))
    data[-1] = (data[-1] & 0xF0) | honda_checksum(msg.frame_id, bytes(data))
    return bytes(data)


def honda_drive(
    db: Any,
    seconds: float = 10.0,
    *,
    kmh: Callable[[float], float] = lambda t: min(60.0, 10.0 * t),
    t0: float = T0,
    wheel_rl: Callable[[float, float], float] | None = None,
    gap: tuple[float, float] | None = None,
    background: int = 20,
    commands: bool = True,
    repeat_counter: bool = False,
) -> list[Any]:
    """A synthetic Honda drive: ``kmh(t)`` on every source, ``wheel_rl(t, v)`` to fault
    that wheel, ``gap`` = (from, to) [s] without any frame, ``background`` ids not in the
    map at 50 Hz, both controllers' command frames at 100 Hz."""
    can = _can()
    msgs = []
    n = round(seconds * 100)
    for i in range(n):
        t = i * 0.01
        if gap is not None and gap[0] <= t < gap[1]:
            continue
        v = kmh(t)
        ts = t0 + t
        c = 0 if repeat_counter else i % 4
        msgs.append(can.Message(timestamp=ts, arbitration_id=0x158, is_extended_id=False,
                                data=honda_data(db, "ENGINE_DATA", {"XMISSION_SPEED": v}, c)))
        if i % 2 == 0:
            rl = v if wheel_rl is None else wheel_rl(t, v)
            wheels = {"WHEEL_SPEED_FL": v, "WHEEL_SPEED_FR": v, "WHEEL_SPEED_RL": rl,
                      "WHEEL_SPEED_RR": v}
            msgs.append(can.Message(timestamp=ts + 0.0005, arbitration_id=0x1D0,
                                    data=honda_data(db, "WHEEL_SPEEDS", wheels),
                                    is_extended_id=False))
        if i % 10 == 0:
            msgs.append(can.Message(
                timestamp=ts + 0.001, arbitration_id=0x309, is_extended_id=False,
                data=honda_data(db, "CAR_SPEED", {"CAR_SPEED": v}, (i // 10) % 4)))
        if commands:
            for fid, b in ((0xE4, 1), (0xE5, 2)):
                msgs.append(can.Message(timestamp=ts + 0.002, arbitration_id=fid,
                                        data=bytes([b, i & 0xFF, 0, 0, 0]),
                                        is_extended_id=False))
        if i % 2 == 1:
            for k in range(background):
                msgs.append(can.Message(timestamp=ts + 0.003 + k * 1e-5,
                                        arbitration_id=0x400 + k,
                                        data=bytes([(i * 7 + k) & 0xFF] * 8),
                                        is_extended_id=False))
    return msgs


def write_log(path: str | Path, msgs: list[Any]) -> Path:
    """``msgs`` written by python-can's logger for ``path``'s suffix (.log, .asc, .blf, ...)."""
    with _can().Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    return Path(path)


def _toyota_kmh(s: float) -> float:
    """Up to 40 km/h, held; from 24 s down to 30 km/h (below the default handover speed)."""
    return min(40.0, 20.0 * s) if s < 24.0 else max(30.0, 40.0 - 10.0 * (s - 24.0))


def sample_drive(name: str) -> list[Any]:
    """The messages of sample ``name`` (module docstring)."""
    if name == "toyota_speed":
        return toyota_drive(3000, silent=(12.0, 14.0), bad=(20.0, 22.0), kmh=_toyota_kmh)
    if name == "honda_speed":
        return honda_drive(honda_db(), 30.0, kmh=lambda t: min(50.0, 8.0 * t),
                           wheel_rl=lambda t, v: 0.7 * v if 15.0 <= t < 18.0 else v,
                           background=4)
    raise ValueError(f"no sample {name!r}; the samples: {', '.join(SAMPLES)}")


def write_samples(folder: str | Path) -> list[Path]:
    """Rebuild every sample log (gzipped candump text) in ``folder``."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    return [write_log(out / f"{name}.log.gz", sample_drive(name)) for name in SAMPLES]


@contextlib.contextmanager
def sample_path(spec: str) -> Iterator[str]:
    """The shipped log for ``sample:NAME`` as a file path while the context lasts (the
    package may be a zip); anything else is passed through."""
    if not spec.startswith(SAMPLE_PREFIX):
        yield spec
        return
    name = spec[len(SAMPLE_PREFIX):]
    if name not in SAMPLES:
        raise ValueError(f"{spec}: no such sample; the samples: "
                         + ", ".join(SAMPLE_PREFIX + s for s in SAMPLES))
    ref = resources.files(__package__) / "data" / "samples" / f"{name}.log.gz"
    with resources.as_file(ref) as p:
        yield str(p)


if __name__ == "__main__":
    for p in write_samples(Path(__file__).resolve().parent / "data" / "samples"):
        print(f"wrote {p} ({p.stat().st_size} bytes)")
