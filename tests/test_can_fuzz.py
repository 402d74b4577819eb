"""Generated malformed CAN logs through ``replay`` (issue 30): no hang, no traceback (raised,
or printed by a library) and no silent acceptance of a certainly broken file, in every
format. 180 files here; ``python benchmarks/fuzz_logs.py --files 10000`` runs the
whole corpus (docs/can.md has its figures). The harness itself is checked on runs that do
hang, raise, print a traceback or say nothing."""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("can")
pytest.importorskip("cantools")

import can_fuzz as cf

from rta_sdk.integrations.can.dbc import load_dbc
from rta_sdk.integrations.can.mapping import load_map, resolve, shipped_map
from rta_sdk.integrations.can.replay import ReplayReport, replay


def _runner():
    smap = load_map(shipped_map("toyota_speed"))
    db, _ = load_dbc(resolve(smap, smap.dbc.path), strict=smap.dbc.strict)
    return lambda p: replay(p, smap, db, use_kalman=False)


def test_malformed_logs_are_refused_or_reported_never_hang_or_crash(tmp_path: Path) -> None:
    run = _runner()
    outcomes: collections.Counter[str] = collections.Counter()
    bad: list[str] = []
    formats = set()
    for p, case in cf.corpus(tmp_path, 180, seed=11):
        o, detail = cf.classify(p, case.kind, 20.0, run)
        outcomes[o] += 1
        formats.add(case.suffix)
        if o in ("hang", "traceback", "silent"):
            bad.append(f"{case.name}{case.suffix}: {o}: {detail}")
    assert not bad, bad[:10]
    assert formats == {*cf.TEXT, *cf.BINARY, *(f"{s}.gz" for s in cf.TEXT)}
    assert outcomes["refused"] > 20 and outcomes["reported"] > 20


def test_the_harness_sees_what_it_is_for(tmp_path: Path) -> None:
    p = tmp_path / "x.log"
    p.write_text("(1.0) can0 0B4#00\n")

    def raises(_: Path) -> ReplayReport:
        raise ValueError("boom")

    def hangs(_: Path) -> ReplayReport:
        time.sleep(5)
        raise AssertionError("not reached")

    def prints(_: Path) -> ReplayReport:
        sys.stderr.write("Traceback (most recent call last):\n  File x\nKeyError: 1\n")
        return ReplayReport(log=str(p))

    def quiet(_: Path) -> ReplayReport:
        return ReplayReport(log=str(p))

    assert cf.classify(p, "broken", 5.0, raises)[0] == "traceback"
    assert cf.classify(p, "broken", 0.2, hangs)[0] == "hang"
    assert cf.classify(p, "any", 5.0, prints) == ("traceback", "printed: KeyError: 1")
    assert cf.classify(p, "broken", 5.0, quiet)[0] == "silent"
    assert cf.classify(p, "any", 5.0, quiet)[0] == "clean"


def test_a_damaged_mf4_gives_one_line_not_asammdfs_traceback(tmp_path: Path) -> None:
    import random

    pytest.importorskip("asammdf")
    seed = cf.write_seed(tmp_path, ".mf4").read_bytes()
    rng = random.Random(5)
    run = _runner()
    said = []
    for k in range(10):
        b = bytearray(seed)
        for _ in range(6):
            b[rng.randrange(len(b))] = rng.randrange(256)
        p = tmp_path / f"flip{k}.mf4"
        p.write_bytes(bytes(b))
        o, detail = cf.classify(p, "any", 20.0, run)
        assert o != "traceback", detail
        said += [x for x in run(p).problems if "MF4 reader (asammdf) reported" in x]
    assert said  # asammdf did complain about some: as one line each
