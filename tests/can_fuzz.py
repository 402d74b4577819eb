"""Malformed CAN logs, generated: the corpus of issue 30 ("0 hangs, 0 silent acceptances,
0 tracebacks over at least 10^4 malformed log files, all formats"), shared by
``tests/test_can_fuzz.py`` (a few hundred files in CI) and ``benchmarks/fuzz_logs.py`` (the
whole corpus, with a progress bar).

Seeds are short valid drives written by python-can's own writers in every format rta
replay reads (candump, CSV, Vector ASC, PEAK TRC, BLF, MF4; gzip for the text ones), then
mutated. Each mutation has an expected outcome:

- ``broken`` (the file is certainly not a valid log: cut inside a line or an object, a
  line of junk, an absurd or non-finite timestamp, random bytes under the format's name, an
  empty file): the replay must refuse it (exit 2) or say what it skipped (a problem or a
  note); exit 0 without a word is a *silent acceptance*;
- ``any`` (byte flips, which may land in a frame's data and leave a valid log): only hangs
  and tracebacks count.

Outcomes (:func:`classify`): ``refused``, ``reported``, ``silent``, ``clean`` (an ``any``
file read without remark), ``traceback`` (any exception but the SDK's own errors), ``hang``
(longer than the time limit).
"""

from __future__ import annotations

import gzip
import os
import random
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TEXT = (".log", ".csv", ".asc", ".trc")
BINARY = (".blf", ".mf4")
ABSURD_TIMES = ("inf", "-inf", "nan", "1e400", "1e12", "-1e12", "99999999999999999999",
                "0x10", "1.5.3", "")


def sample_messages(n: int = 120) -> list[Any]:
    """The first ``n`` frames of the shipped Toyota sample drive (python-can messages): a
    seed the Toyota map decodes, so that a clean replay of it says nothing."""
    from importlib import resources

    import can

    sample = resources.files("rta_sdk.integrations.can").joinpath("data", "samples",
                                                                   "toyota_speed.log.gz")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "sample.log"
        p.write_bytes(gzip.decompress(sample.read_bytes()))
        out = []
        for m in can.LogReader(str(p)):
            out.append(m)
            if len(out) >= n:
                break
    return out


def write_seed(folder: Path, suffix: str, n: int = 120, seed: int = 0) -> Path:
    """A valid drive (the first ``n`` frames of the shipped Toyota sample) in ``suffix``'s
    format, written by python-can."""
    import can

    path = folder / f"seed{suffix}"
    msgs = sample_messages(n)
    gz = suffix.endswith(".gz")
    target = folder / f"seed{suffix[:-3]}" if gz else path
    with can.Logger(str(target)) as w:
        for m in msgs:
            m.channel = 0
            w.on_message_received(m)
    if gz:
        path.write_bytes(gzip.compress(target.read_bytes()))
        target.unlink()
    return path


@dataclass(frozen=True)
class Case:
    name: str
    suffix: str
    kind: str  # "broken" | "any"
    data: bytes


def _lines(text: bytes) -> list[bytes]:
    return text.splitlines(keepends=True)


def _replace_time(line: bytes, suffix: str, value: str) -> bytes:
    """The line with its timestamp field replaced by ``value`` (as it sits in the format)."""
    s = line.decode("latin-1")
    if suffix == ".log":  # (1700000000.100000) can0 0B4#...
        if s.startswith("("):
            end = s.find(")")
            return ("(" + value + s[end:]).encode("latin-1")
    elif suffix == ".csv":  # timestamp,arbitration_id,extended,remote,error,dlc,data
        parts = s.split(",", 1)
        if len(parts) == 2:
            return (value + "," + parts[1]).encode("latin-1")
    else:  # ASC "   0.100000 1  B4  Rx d 8 ..." / TRC "     1)       100.0 Rx ..."
        toks = s.split()
        if toks:
            i = 1 if suffix == ".trc" and len(toks) > 1 else 0
            old = toks[i]
            at = s.find(old)
            return (s[:at] + value + s[at + len(old):]).encode("latin-1")
    return line


def _frame_lines(lines: list[bytes], suffix: str) -> list[int]:
    """Indices of the lines that carry a frame (not a header or a comment)."""
    out = []
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s:
            continue
        frame = (
            (suffix == ".log" and s.startswith(b"("))
            or (suffix == ".csv" and s[:1].isdigit())
            or (suffix == ".asc" and s[:1].isdigit() and b" Rx " in ln)
            or (suffix == ".trc" and s[:1].isdigit() and b")" in s[:10])
        )
        if frame:
            out.append(i)
    return out


def mutations(seed: bytes, suffix: str, rng: random.Random) -> Iterator[Case]:
    """A few malformed variants of one seed file (its uncompressed bytes)."""
    base = suffix.removesuffix(".gz")
    yield Case("random-bytes", suffix, "broken",
               bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4096))))
    yield Case("empty", suffix, "broken", b"")
    if base in TEXT:
        lines = _lines(seed)
        frames = _frame_lines(lines, base)
        if frames:
            i = rng.choice(frames)
            ln = lines[i].rstrip(b"\r\n")
            # where a cut leaves no valid frame: candump before the '#' (a shorter data field
            # is a valid, shorter frame), CSV before its last field, elsewhere anywhere
            end = {".log": ln.find(b"#"), ".csv": ln.rfind(b",")}.get(base, len(ln) - 1)
            start = len(ln) - len(ln.lstrip()) + 1  # at least one character of the line
            cut = rng.randrange(start, max(end, start + 1))
            # cut inside the last frame line, at a point that leaves it unparseable
            last = frames[-1]
            tail = lines[last].rstrip(b"\r\n")
            yield Case("cut-mid-line", suffix, "broken",
                       b"".join(lines[:last]) + tail[: max(1, len(tail) // 2 - 1)])
            bad = list(lines)
            bad.insert(i, bytes(rng.randrange(33, 127) for _ in range(rng.randrange(5, 80)))
                       + b"\n")
            yield Case("junk-line", suffix, "broken", b"".join(bad))
            value = rng.choice(ABSURD_TIMES)
            bad = list(lines)
            bad[i] = _replace_time(lines[i], base, value)
            if bad[i] != lines[i]:
                yield Case(f"time={value or 'blank'}", suffix, "broken", b"".join(bad))
            bad = list(lines)
            bad[i] = ln[:cut] + b"\n"
            yield Case("cut-line", suffix, "broken", b"".join(bad))
    else:
        if len(seed) > 64:
            at = rng.randrange(32, len(seed) - 8)
            yield Case("truncated", suffix, "broken", seed[:at])
    flipped = bytearray(seed)
    for _ in range(rng.randrange(1, 8)):
        if flipped:
            flipped[rng.randrange(len(flipped))] = rng.randrange(256)
    yield Case("byte-flips", suffix, "any", bytes(flipped))


def encoded(case: Case) -> bytes:
    return gzip.compress(case.data) if case.suffix.endswith(".gz") else case.data


class _TimeoutError(Exception):
    pass


def classify(path: Path, kind: str, limit_s: float, run: Callable[[Path], Any]) -> tuple[str, str]:
    """(outcome, detail) of replaying ``path`` with ``run`` (returns a ReplayReport)."""
    from rta_sdk import RtaError

    def alarm(signum: int, frame: Any) -> None:
        raise _TimeoutError

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, limit_s)
    t0 = time.perf_counter()
    # whatever anyone writes to stderr meanwhile (a library's logged traceback included),
    # caught at the file descriptor
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as err:
        os.dup2(err.fileno(), 2)
        old_stderr = sys.stderr  # and Python-level writes, where stderr is not fd 2 (pytest)
        sys.stderr = open(err.fileno(), "w", closefd=False)
        try:
            rep = run(path)
        except _TimeoutError:
            return "hang", f"still running after {limit_s:g} s"
        except RtaError as exc:
            return "refused", str(exc)[:200]
        except Exception as exc:  # the finding this harness is for
            return "traceback", f"{type(exc).__name__}: {exc}"[:300]
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
            sys.stderr.flush()
            sys.stderr.close()
            sys.stderr = old_stderr
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        printed = err.read().decode("utf-8", "replace")
    if "Traceback" in printed:
        return "traceback", "printed: " + printed.strip().splitlines()[-1][:200]
    took = time.perf_counter() - t0
    if rep.input_error or rep.exit_code == 2:
        return "refused", "; ".join(rep.problems)[:200]
    if rep.problems or rep.notes:
        return "reported", "; ".join([*rep.problems, *rep.notes])[:200]
    return ("silent" if kind == "broken" else "clean"), f"exit {rep.exit_code} in {took:.2f} s"


def corpus(folder: Path, n_files: int, seed: int = 0) -> Iterator[tuple[Path, Case]]:
    """``n_files`` malformed logs in ``folder`` (written one at a time and yielded), drawn
    evenly over the formats; each seed file is mutated with its own random stream."""
    rng = random.Random(seed)
    suffixes = [*TEXT, *BINARY, *(f"{s}.gz" for s in TEXT)]
    seeds: dict[str, bytes] = {}
    for sfx in suffixes:
        p = write_seed(folder, sfx, seed=seed)
        raw = p.read_bytes()
        seeds[sfx] = gzip.decompress(raw) if sfx.endswith(".gz") else raw
        p.unlink()
    made = 0
    while made < n_files:
        for sfx in suffixes:
            for case in mutations(seeds[sfx], sfx, rng):
                if made >= n_files:
                    return
                p = folder / f"{made:06d}-{case.name.replace('=', '_')}{sfx}"
                p.write_bytes(encoded(case))
                made += 1
                yield p, case
                p.unlink()
