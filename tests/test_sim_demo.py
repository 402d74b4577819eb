"""``rta sim demo``'s GIF and panel: the ego's colours survive the GIF's palette, the plan
line is never stale, the camera summary counts dropouts (extras sim and plot)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("highway_env")
pytest.importorskip("PIL")

from PIL import Image

from rta_sdk._cli import main
from rta_sdk._types import PlannerAdvice, Reason
from rta_sdk.lab.sim.demo import (
    LEARNED_RGB,
    RESERVED_RGB,
    SAFETY_RGB,
    TRAFFIC_RGB,
    advice_line,
    gif_palette,
)
from rta_sdk.lab.sim.testbed import PERFORMANT


def _frame(colour: tuple[int, int, int], seed: int) -> Image.Image:
    # a noisy "camera" half (hundreds of colours) and an ego-coloured patch beside a
    # near-orange yellow: an adaptive palette of a few colours merges such neighbours
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, (64, 128, 3), dtype=np.uint8)
    a[:, 64:] = (232, 196, 48)
    a[20:40, 80:100] = colour
    a[40:50, 80:100] = TRAFFIC_RGB
    return Image.fromarray(a)


def test_the_palette_keeps_the_egos_and_the_traffics_colours_exact() -> None:
    frames = [_frame(SAFETY_RGB if i % 2 else LEARNED_RGB, i) for i in range(8)]
    pal = gif_palette(Image, frames)
    for i, im in enumerate(frames):
        q = im.quantize(palette=pal, dither=Image.Dither.NONE).convert("RGB")
        assert q.getpixel((90, 30)) == (SAFETY_RGB if i % 2 else LEARNED_RGB)
        assert q.getpixel((90, 45)) == TRAFFIC_RGB
    colours = {tuple(pal.getpalette()[3 * j : 3 * j + 3]) for j in range(len(RESERVED_RGB))}
    assert colours == set(RESERVED_RGB)


def _fr(controller: str, reason: Reason, planner: PlannerAdvice | None = None,
        shadow: str | None = None, t: float = 12.0) -> SimpleNamespace:
    d = SimpleNamespace(controller=controller, reason=reason, planner=planner, shadow=shadow)
    return SimpleNamespace(decision=d, t_s=t)


def test_the_plan_line_is_labelled_and_never_stale() -> None:
    done = PlannerAdvice(0, True, 300, 4.0, "iterations", (0.412, 0.397), (200, 100))
    line = advice_line(_fr("idm", Reason.PLANNER_KEEP, done), "-")
    assert line == "learned @12s Q learned +0.41 idm +0.40"
    assert advice_line(_fr("idm", Reason.PLANNING), line) == "searching"
    assert advice_line(_fr("idm", Reason.KEEP), line) == line  # the advice still stands
    assert advice_line(_fr(PERFORMANT, Reason.KEEP), line) == "-"  # stale once handed back
    assert advice_line(_fr("idm", Reason.KEEP, shadow=PERFORMANT), line) == line


@pytest.mark.slow
def test_the_demo_gif_and_its_camera_summary(tmp_path: Path, capsys) -> None:
    route = tmp_path / "short.json"
    route.write_text(json.dumps({"name": "short", "segments": [
        {"family": "highway", "lanes": 3, "density": 3, "length_m": 150}]}))
    gif = tmp_path / "demo.gif"
    mcap = tmp_path / "demo.mcap"
    argv = ["sim", "demo", "--route", str(route), "--fault", "intermittent", "--gif", str(gif),
            "--mcap", str(mcap)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    # the MCAP: a record per step and the camera frame of each step that had one, as PNG
    pytest.importorskip("mcap")
    import base64
    import io

    from rta_sdk.integrations.ros2.mcap_export import read_channels

    ch = read_channels(mcap)
    cams, steps = ch["/rta/camera"], ch["/rta/controller"]
    assert 0 < len(cams) <= len(steps)
    first = Image.open(io.BytesIO(base64.b64decode(cams[0][1]["data"])))
    assert first.format == "PNG" and first.size[0] > 8
    step_times = {t for t, _ in steps}
    assert all(t in step_times for t, _ in cams)  # each frame at its step's time
    line = next(x for x in out.splitlines() if x.startswith("camera: "))
    assert "lens fault(s)" in line and "dropout(s)" in line and "[]" not in line
    im = Image.open(gif)
    assert im.n_frames > 5
    got: set[tuple[int, int, int]] = set()
    for i in range(im.n_frames):  # the colours as a viewer shows them, frame by frame
        im.seek(i)
        got |= {c for _, c in im.convert("RGB").getcolors(1 << 16)}
    assert {LEARNED_RGB, TRAFFIC_RGB} <= got
    if " 0 forward" not in out:  # the safety controller drove at some point
        assert SAFETY_RGB in got
