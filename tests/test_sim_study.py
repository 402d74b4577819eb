"""The closed-loop study (``rta sim run``, ``rta sim report``): what it runs, that a seed gives
the same results file, and that the verdict rules read the numbers the way
docs/results-closed-loop.md says (extra sim)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("highway_env")
pytest.importorskip("scipy")

from rta_sdk._cli import main
from rta_sdk._errors import ConfigError
from rta_sdk.lab.campaigns import InlineExecutor
from rta_sdk.lab.sim import report as rp
from rta_sdk.lab.sim.grid import run_grid
from rta_sdk.lab.sim.study import (
    ABLATION_CONFIGS,
    MAIN_CONFIGS,
    PARTS,
    QUICK_PLAN,
    StudyPlan,
    planner_variants,
    study_tasks,
)
from rta_sdk.lab.sim.testbed import HOST_COLUMNS

HOST = HOST_COLUMNS  # measured on the host's clock, not a function of the seed


def test_the_default_plan_is_the_issue_grid() -> None:
    tasks = study_tasks(StudyPlan())
    assert len(tasks) == len(MAIN_CONFIGS) * 4 * 3 * 30  # configs x families x faults x seeds
    cell = [t for t in tasks if t.config == "DS" and t.fault == "permanent"
            and dict(t.tags)["scenario"] == "merge"]
    assert len(cell) == 30 and len({t.seed for t in cell}) == 30
    # common random numbers: every configuration meets the same route for a seed
    same = {(t.route, t.fault) for t in tasks if t.seed == 7 and dict(t.tags)["scenario"]
            == "roundabout" and t.fault == "none"}
    assert same == {("random-7-roundabout", "none")}


def test_every_part_has_its_variants() -> None:
    tasks = study_tasks(StudyPlan(parts=PARTS, seeds=1, study_seeds=2, families=("merge",)))
    by_part: dict[str, set[tuple[str, str]]] = {}
    for t in tasks:
        by_part.setdefault(dict(t.tags)["part"], set()).add((t.config, dict(t.tags)["variant"]))
    assert {c for c, _ in by_part["ablation"]} == {"GS", "DS", *ABLATION_CONFIGS}
    assert len(by_part["sensitivity"]) == 9
    assert {v for _, v in by_part["planner"]} == {n for n, _ in planner_variants()}
    sens = [t for t in tasks if dict(t.tags)["part"] == "sensitivity"]
    assert all(dict(t.overrides)["reward"]["a2"] == 1.0 for t in sens)
    budget = [t for t in tasks if dict(t.tags)["variant"] == "budget_ms=5"]
    assert budget and dict(budget[0].overrides)["planning"]["budget_ms"] == 5.0


@pytest.mark.parametrize(("kw", "key"), [({"parts": ("main", "nope")}, "parts"),
                                         ({"families": ("desert",)}, "families"),
                                         ({"faults": ("blur",)}, "faults"),
                                         ({"seeds": 0}, "seeds")])
def test_a_bad_plan_names_the_key(kw: dict[str, Any], key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        StudyPlan(**kw)


def test_quick_study_runs_reports_and_repeats(tmp_path: Path, capsys) -> None:
    """`rta sim run --quick` (every part, one family, one seed) on two local workers writes
    the episodes and the report; the same seed run again, in this process, gives the same
    rows (the time-bounded planner variants excepted: their budget is the host's time)."""
    out = tmp_path / "quick"
    assert main(["sim", "run", "--quick", "--workers", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "claim 1" in text and "claim 3" in text
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    tasks = study_tasks(QUICK_PLAN)
    assert len(rows) == len(tasks)
    assert [r["part"] for r in rows] == [dict(t.tags)["part"] for t in tasks]
    for name in ("report.md", "summary.csv", "tests.json", "verdicts.json", "box_none.png",
                 "sensitivity.png", "planner.png", "study.json"):
        assert (out / name).is_file(), name
    ver = json.loads((out / "verdicts.json").read_text())
    # the paper's three claims and claim 3 by the planner itself (the ablation part)
    assert [v["claim"][:2] for v in ver] == ["1:", "2:", "3:", "3b"]
    assert all(v["verdict"] in ("shown", "refuted", "not shown") for v in ver)
    assert "## The kinematic envelope (main part)" in (out / "report.md").read_text()
    again_idx = [i for i, t in enumerate(tasks) if not dict(t.tags)["variant"].startswith(
        "budget")][::14]
    again = run_grid([tasks[i] for i in again_idx], executor=InlineExecutor())
    for i, row in zip(again_idx, again, strict=True):
        want = {k: v for k, v in rows[i].items() if k not in HOST}
        got = {k: str(v) for k, v in row.items() if k not in HOST}
        assert got == want
    # the report is rebuilt from the folder alone
    (out / "report.md").unlink()
    assert main(["sim", "report", str(out)]) == 0
    assert (out / "report.md").is_file()


def test_report_of_a_missing_folder_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["sim", "report", str(tmp_path / "none")]) == 2
    assert "episodes.csv not found" in capsys.readouterr().err


HEADER = "part,scenario,config,route,fault,seed,completed,travel_time_s\n"
GOOD = "main,merge,idm,random-1-merge,none,1,True,112.5\n"


@pytest.mark.parametrize(("text", "expect"), [
    ("a,b\n1,2\n", "columns ['config', 'fault', 'seed', 'completed'] missing"),
    (HEADER + GOOD + "main,merge,idm,random-1-merge,none,1,True\n", "line 3: 8 columns"),
    (HEADER + GOOD + GOOD.replace("112.5", "fast"), "line 3: column 'travel_time_s': 'fast'"),
    (HEADER + GOOD.replace(",1,True", ",x,True"), "line 2: column 'seed': 'x'"),
    (HEADER + GOOD.replace(",1,True", ",,True"), "line 2: column 'seed': ''"),
    (HEADER + GOOD.replace("True", "yes"), "line 2: column 'completed': 'yes'; allowed"),
    ("", "columns ['config', 'fault', 'seed', 'completed'] missing"),
])
def test_a_malformed_episodes_file_is_a_clear_error(tmp_path: Path, capsys, text: str,
                                                    expect: str) -> None:
    (tmp_path / "episodes.csv").write_text(text, encoding="utf-8")
    with pytest.raises(rp.StudyFileError, match=None) as e:
        rp.load_rows(tmp_path)
    assert expect in str(e.value), str(e.value)
    # the command says the same, on stderr, and fails without a traceback
    assert main(["sim", "report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert expect in err and "Traceback" not in err


def test_a_binary_episodes_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "episodes.csv").write_bytes(b"\xff\xfe\x00garbage\x00")
    with pytest.raises(rp.StudyFileError, match="cannot be read as CSV"):
        rp.load_rows(tmp_path)


def test_a_wellformed_file_loads_typed_rows(tmp_path: Path) -> None:
    (tmp_path / "episodes.csv").write_text(HEADER + GOOD, encoding="utf-8")
    (r,) = rp.load_rows(tmp_path)
    assert (r["seed"], r["completed"], r["failed"], r["travel_time_s"]) == (1, True, False, 112.5)


# -- the verdict rules on constructed rows -------------------------------------------------
def _row(config: str, fault: str, seed: int, *, failed: bool = False, time_s: float = 100.0,
         rev: int = 0, scenario: str = "highway") -> dict[str, Any]:
    return {"part": "main", "variant": "", "config": config, "scenario": scenario,
            "fault": fault, "seed": seed, "completed": not failed, "failed": failed,
            "collision": failed, "collided_with": "vehicle" if failed else "",
            "timeout": False, "travel_time_s": time_s, "infraction_score": 1.0,
            "forward_switches": 1, "reverse_switches": rev, "performant_share": 0.5,
            "time_learned_s": 50.0, "time_idm_s": 50.0, "planner_decisions": 0,
            "planner_ms_mean": 0.0, "planner_ms_p99": 0.0}


def _grid(ds_fail: int, ds_time: float, ds_rev: int, gs_rev: int, n: int = 40
          ) -> list[dict[str, Any]]:
    rows = []
    for fault in ("none", "permanent", "intermittent"):
        for s in range(n):
            # the learned policy fails 10/40 without faults, 20/40 with them
            rows.append(_row("learned", fault, s, failed=s < (10 if fault == "none" else 20),
                             time_s=100.0 + s % 5))
            rows.append(_row("idm", fault, s, time_s=140.0))
            rows.append(_row("SA", fault, s, time_s=135.0))
            rows.append(_row("GS", fault, s, time_s=110.0, rev=gs_rev))
            rows.append(_row("DS", fault, s, failed=s < ds_fail, time_s=ds_time + s % 5,
                             rev=ds_rev))
    return rows


def _verdicts(rows: list[dict[str, Any]]) -> list[str]:
    return [v["verdict"] for v in rp.verdicts(rows, rp.main_tests(rows))]


def test_verdicts_on_a_grid_where_every_claim_holds() -> None:
    assert _verdicts(_grid(ds_fail=0, ds_time=105.0, ds_rev=1, gs_rev=3)) == ["shown"] * 3


def test_verdicts_on_a_grid_where_every_claim_fails() -> None:
    # DS fails 12/40 against IDM's 0/40, is 40 % slower, and switches back more than GS
    got = _verdicts(_grid(ds_fail=12, ds_time=140.0, ds_rev=4, gs_rev=1))
    assert got == ["refuted", "refuted", "refuted"]


def test_claim_one_wants_at_most_one_failure_more_than_idm_and_names_idms_interval() -> None:
    # DS 2/40 against IDM's 0/40: not significant (p = 0.25), but two more: not shown
    v = rp.claim_safety(rows := _grid(ds_fail=2, ds_time=105.0, ds_rev=1, gs_rev=3),
                        rp.main_tests(rows))
    assert v["verdict"] == "not shown"
    assert "IDM's rate 95 % CI 0.0-8.8 %" in v["evidence"][0]
    # one more is within the rule
    rows = _grid(ds_fail=1, ds_time=105.0, ds_rev=1, gs_rev=3)
    assert rp.claim_safety(rows, rp.main_tests(rows))["verdict"] == "shown"


def test_clopper_pearson_intervals() -> None:
    assert rp.clopper_pearson(0, 40) == (0.0, pytest.approx(0.0881, abs=1e-4))
    lo, hi = rp.clopper_pearson(5, 100)
    assert (lo, hi) == (pytest.approx(0.0164, abs=1e-4), pytest.approx(0.1128, abs=1e-4))
    assert rp.clopper_pearson(3, 3)[1] == 1.0


def test_claim_two_is_not_judged_where_the_performant_controller_mostly_fails() -> None:
    rows = [r for r in _grid(ds_fail=0, ds_time=140.0, ds_rev=1, gs_rev=3)
            if r["fault"] != "none"]  # learned fails 20/40 under faults: not "most complete"
    v = rp.claim_speed(rows)
    assert v["verdict"] == "not shown" and v["cells"] == 0
    assert all("not applicable" in e for e in v["evidence"])


def test_bootstrap_and_paired_tests() -> None:
    lo, hi = rp.bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert lo < 3.5 < hi
    assert rp.bootstrap_ci([2.0, 2.0]) == (2.0, 2.0)
    assert rp.wilcoxon_paired([1, 2, 3], [1, 2, 3]) == 1.0
    assert rp.wilcoxon_paired(list(range(20)), [x + 5 for x in range(20)], "less") < 0.001
    assert rp.fisher(0, 40, 10, 40, "less") < 0.01
    # the ratio of medians: its interval holds the observed ratio and is seeded
    ds, perf = [110.0 + i % 7 for i in range(30)], [100.0 + i % 5 for i in range(30)]
    lo, hi = rp._ratio_ci(ds, perf)
    assert lo < float(np.median(ds) / np.median(perf)) < hi and hi - lo < 0.2
    assert rp._ratio_ci(ds, perf) == (lo, hi)
    assert rp._ratio_ci([2.0, 2.0], [1.0]) == (2.0, 2.0)


def _fake_episode(calls: list[Any]) -> Any:
    """Stands in for a testbed episode (the subject here is keeping and resuming rows)."""

    def one(task: Any) -> dict[str, Any]:
        calls.append(task)
        return {**dict(task.tags), "config": task.config, "route": task.route,
                "fault": task.fault, "seed": task.seed, "completed": True,
                "travel_time_s": 1.0 + task.seed}

    return one


def test_an_interrupted_run_keeps_its_rows_and_resumes(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from rta_sdk.lab.sim import grid
    from rta_sdk.lab.sim.study import PARTIAL, run_study

    calls: list[Any] = []
    monkeypatch.setattr(grid, "_one", _fake_episode(calls))
    plan = StudyPlan(parts=("main",), seeds=2, families=("highway",), faults=("none",))
    tasks = study_tasks(plan)
    seen: list[int] = []

    def stop_after_five(k: int) -> None:
        seen.append(k)
        if len(seen) == 5:
            raise KeyboardInterrupt  # Ctrl-C during the sixth episode

    with pytest.raises(KeyboardInterrupt):
        run_study(tmp_path, plan, executor=InlineExecutor(), progress=stop_after_five)
    assert not (tmp_path / "episodes.csv").exists()
    lines = (tmp_path / PARTIAL).read_text().splitlines()
    assert len(lines) == 1 + 5  # the plan, then a row per finished episode
    # a kill in the middle of writing the fifth row
    (tmp_path / PARTIAL).write_text("\n".join(lines)[:-10])
    calls.clear()
    run_study(tmp_path, plan, executor=InlineExecutor())
    assert len(calls) == len(tasks) - 4  # four rows kept; the cut one runs again
    rows = list(csv.DictReader((tmp_path / "episodes.csv").open()))
    assert [(r["config"], int(r["seed"])) for r in rows] == [(t.config, t.seed) for t in tasks]
    assert not (tmp_path / PARTIAL).exists()
    # another plan in the same folder does not take the old rows: they are set aside
    (tmp_path / PARTIAL).write_text(lines[0] + "\n" + lines[1] + "\n")
    other = StudyPlan(parts=("main",), seeds=1, families=("merge",), faults=("none",))
    calls.clear()
    run_study(tmp_path, other, executor=InlineExecutor())
    assert len(calls) == len(study_tasks(other))
    assert (tmp_path / (PARTIAL + ".old")).is_file()
