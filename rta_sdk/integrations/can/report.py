"""The replay's report: a summary as JSON, and a timeline as PNG (extra ``plot``).

``out`` names both files: ``out.json`` and ``out.png``, the name given plus the suffix
(``--report runs/drive.log`` writes ``runs/drive.log.json``), except that a name ending in
``.json`` or ``.png`` is used as it is for that file.

The timeline: each speed source's value (a gap where it was not fresh), the fused speed (a
gap where the speed check could not judge), the combined verdict as background bands; one
band row per source with its own verdict; the controller in charge with alarms and faults.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rta_sdk import RtaError

from .replay import ReplayReport

VERDICT_COLOURS = {1: "#f2c744", 2: "#d9453b", 3: "#9a9a9a"}  # WARNING, CRITICAL, UNKNOWN
VERDICT_NAMES = {0: "OK", 1: "WARNING", 2: "CRITICAL", 3: "UNKNOWN"}


def report_paths(out: str | Path) -> tuple[Path, Path]:
    o = Path(out)
    if o.suffix.lower() in (".json", ".png"):
        base = o.with_suffix("")
        return base.with_name(base.name + ".json"), base.with_name(base.name + ".png")
    return o.with_name(o.name + ".json"), o.with_name(o.name + ".png")


def write_report(rep: ReplayReport, out: str | Path, *, plot: bool = True) -> list[Path]:
    """Write the summary (and, with matplotlib installed and ``plot``, the timeline)."""
    js, png = report_paths(out)
    try:
        js.parent.mkdir(parents=True, exist_ok=True)
        js.write_text(json.dumps(rep.summary(), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise RtaError(f"{js}: cannot write the report ({exc.strerror or exc})") from exc
    written = [js]
    if plot and rep.timeline.get("t"):
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            return written
        plot_timeline(rep, png)
        written.append(png)
    return written


def _spans(t: Sequence[float], levels: Sequence[int], dt: float) -> list[tuple[float, float, int]]:
    """Runs of equal level: (start [s], width [s], level)."""
    out: list[tuple[float, float, int]] = []
    if not t:
        return out
    start, cur = t[0], levels[0]
    for i in range(1, len(t)):
        if levels[i] != cur:
            out.append((start, t[i] - start, cur))
            start, cur = t[i], levels[i]
    out.append((start, t[-1] + dt - start, cur))
    return out


def plot_timeline(rep: ReplayReport, png: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    tl: dict[str, Any] = rep.timeline
    t = tl["t"]
    dt = (t[1] - t[0]) if len(t) > 1 else 0.05
    sources: list[str] = tl["sources"]
    fig, ax = plt.subplots(
        3,
        1,
        figsize=(10, 6.5),
        sharex=True,
        gridspec_kw={"height_ratios": [3, max(1, len(sources)) * 0.35 + 0.4, 1.2]},
    )
    a0, a1, a2 = ax
    for start, width, lvl in _spans(t, tl["verdict"], dt):
        if lvl in VERDICT_COLOURS:
            a0.axvspan(start, start + width, color=VERDICT_COLOURS[lvl], alpha=0.25, lw=0)
    for s in sources:
        a0.plot(t, tl["value"][s], lw=0.9, label=s)
    fused = [max(v, 0.0) if not math.isnan(v) else math.nan for v in tl["speed"]]
    a0.plot(t, fused, color="k", lw=1.8, label="fused")
    a0.set_ylabel("speed [m/s]")
    a0.legend(loc="upper left", fontsize=7, ncol=min(4, len(sources) + 1))
    for row, s in enumerate(sources):
        for start, width, lvl in _spans(t, tl["source_verdict"][s], dt):
            colour = VERDICT_COLOURS.get(lvl, "#5fae57" if lvl == 0 else "#ffffff")
            a1.broken_barh([(start, width)], (row - 0.4, 0.8), color=colour, lw=0)
    a1.set_yticks(range(len(sources)))
    a1.set_yticklabels(sources, fontsize=7)
    a1.set_ylim(-0.6, len(sources) - 0.4)
    a1.invert_yaxis()
    a1.set_ylabel("source\nverdict", fontsize=8)
    a1.legend(
        handles=[Patch(color="#5fae57", label="OK")]
        + [Patch(color=c, label=VERDICT_NAMES[k]) for k, c in VERDICT_COLOURS.items()],
        loc="upper right",
        fontsize=6,
        ncol=4,
    )
    a2.step(t, tl["controller"], where="post")
    a2.set_yticks(range(len(tl["controllers"])))
    a2.set_yticklabels(tl["controllers"], fontsize=7)
    alarms = [ti for ti, al in zip(t, tl["alarm"]) if al]
    if alarms:
        a2.plot(alarms, [len(tl["controllers"]) - 1] * len(alarms), "r|", ms=8, label="alarm/fault")
        a2.legend(loc="upper right", fontsize=7)
    a2.set_ylabel("in charge")
    a2.set_xlabel("log time [s]")
    a0.set_title(f"{Path(rep.log).name}: speed sources, fused speed and verdicts")
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
