"""``rta sim demo``: one drive through the real arbiter, its decision timeline and a GIF.

The GIF shows the road from above around the ego (green while the learned policy drives,
orange while the safety controller does, a white outline while the policy warms up in
shadow mode), the camera frame as it was delivered (faults and all), the monitors' verdicts,
the camera's age, the decision's reason and the planner's last advice.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .camera import raster_for
from .testbed import PERFORMANT, Episode, EpisodeSpec, Frame, models_for

VIEW_M = 110.0
VIEW_PX = 360
PANEL_PX = 190
LEARNED_RGB = (40, 200, 90)
SAFETY_RGB = (245, 150, 30)
# traffic: a cool grey-blue, far from both of the ego's colours (a yellow traffic merged
# with the orange ego in the GIF's palette while IDM drove)
TRAFFIC_RGB = (150, 170, 205)
VERDICT_RGB = {"OK": (120, 220, 120), "WARNING": (240, 210, 60), "CRITICAL": (240, 70, 60),
               "UNKNOWN": (180, 180, 180)}
TEXT_RGB = (230, 230, 230)
PLAN_RGB = (200, 200, 255)
# colours the GIF's palette holds exactly, whatever else the frames contain
RESERVED_RGB = (LEARNED_RGB, SAFETY_RGB, TRAFFIC_RGB, *VERDICT_RGB.values(), TEXT_RGB,
                PLAN_RGB, (255, 255, 255), (0, 0, 0), (25, 25, 30), (40, 40, 40),
                (200, 200, 200), (240, 150, 150))


class Animator:
    """Draws every ``every``-th step into a list of PIL images."""

    def __init__(self, every: int = 3) -> None:
        from rta_sdk._errors import require_extra

        self._pil = require_extra("PIL.Image", "plot")
        self._draw = require_extra("PIL.ImageDraw", "plot")
        self.every = max(int(every), 1)
        self.images: list[Any] = []
        self._n = 0
        self._advice = "-"

    def __call__(self, fr: Frame) -> None:
        self._advice = advice_line(fr, self._advice)
        self._n += 1
        if (self._n - 1) % self.every:
            return
        self.images.append(self._render(fr))

    def _render(self, fr: Frame) -> Any:
        pil, draw_mod = self._pil, self._draw
        world = fr.world
        ego = world.ego
        raster = raster_for(world.road.network)
        res = raster.res
        half = VIEW_M / 2.0
        x0, y0 = ego.position[0] - half, ego.position[1] - half
        i0 = int((y0 - raster.origin[1]) / res)
        j0 = int((x0 - raster.origin[0]) / res)
        n = int(VIEW_M / res)
        h, w = raster.img.shape[:2]
        crop = np.zeros((n, n, 3), dtype=np.uint8)
        crop[:] = (78, 118, 66)
        si0, sj0 = max(i0, 0), max(j0, 0)
        si1, sj1 = min(i0 + n, h), min(j0 + n, w)
        if si1 > si0 and sj1 > sj0:
            crop[si0 - i0 : si1 - i0, sj0 - j0 : sj1 - j0] = raster.plain[si0:si1, sj0:sj1]
        img = pil.fromarray(crop).resize((VIEW_PX, VIEW_PX), pil.NEAREST)  # type: ignore[attr-defined]
        canvas = pil.new("RGB", (VIEW_PX + PANEL_PX, VIEW_PX), (25, 25, 30))  # type: ignore[attr-defined]
        canvas.paste(img, (0, 0))
        dr = draw_mod.Draw(canvas)  # type: ignore[attr-defined]
        scale = VIEW_PX / VIEW_M

        def px(p: np.ndarray) -> tuple[float, float]:
            return ((p[0] - x0) * scale, (p[1] - y0) * scale)

        d = fr.decision
        for v in world.road.vehicles:
            poly = [px(p) for p in v.polygon()[:4]]
            if v is ego:
                fill = LEARNED_RGB if d.controller == PERFORMANT else SAFETY_RGB
                outline = (255, 255, 255) if d.shadow else (0, 0, 0)
                dr.polygon(poly, fill=fill, outline=outline, width=3 if d.shadow else 1)
            else:
                dr.polygon(poly, fill=TRAFFIC_RGB, outline=(40, 40, 40))
        # the panel (cleared: vehicles beyond the view's edge were drawn into it)
        dr.rectangle((VIEW_PX, 0, VIEW_PX + PANEL_PX, VIEW_PX), fill=(25, 25, 30))
        x = VIEW_PX + 8
        if fr.image is not None:
            cam = pil.fromarray(fr.image).resize((128, 128), pil.NEAREST)  # type: ignore[attr-defined]
            canvas.paste(cam, (x, 6))
        else:
            dr.rectangle((x, 6, x + 128, 134), fill=(0, 0, 0))
            dr.text((x + 20, 60), "no frame", fill=(240, 70, 60))
        y = 140
        lines = [
            (f"t = {fr.t_s:5.1f} s  seg {fr.segment + 1}", (230, 230, 230)),
            (f"{world.spec.family}", (230, 230, 230)),
            (f"drives: {d.controller}", LEARNED_RGB if d.controller == PERFORMANT else
             SAFETY_RGB),
            (f"shadow: {d.shadow or '-'}", (230, 230, 230)),
            (f"{d.reason.value}", (200, 200, 255)),
        ]
        for name, a in sorted(fr.verdicts.items()):
            lines.append((f"{name}: {a.verdict.name}", VERDICT_RGB.get(a.verdict.name,
                                                                      (200, 200, 200))))
        w = fr.weather
        lines.append((f"sun {w.sun_altitude:.0f} rain {w.precipitation:.0f} fog {w.fog:.0f}",
                      (200, 200, 200)))
        lines.append((f"faults: {','.join(fr.faults) or '-'}", (240, 150, 150) if fr.faults
                      else (200, 200, 200)))
        lines.append((f"plan: {self._advice}", PLAN_RGB))
        lines.append((f"v = {ego.speed:4.1f} m/s  sw {d.switches}", (230, 230, 230)))
        for text, colour in lines:
            dr.text((x, y), text[:30], fill=colour)
            y += 15
        return canvas

    def save(self, path: str | Path, frame_ms: int = 100) -> None:
        if not self.images:
            return
        pal = gif_palette(self._pil, self.images)
        none = self._pil.Dither.NONE  # type: ignore[attr-defined]
        frames = [im.quantize(palette=pal, dither=none) for im in self.images]
        frames[0].save(path, save_all=True, append_images=frames[1:], duration=frame_ms,
                       loop=0, optimize=True)


CONTROLLER_NAMES = ("learned", "idm")


def advice_line(fr: Frame, previous: str) -> str:
    """The panel's "plan:" line: the planner's advice while the safety controller drives
    (labelled Q values, and since when), "searching" while a decision is planned, "-" while
    the learned policy drives (an older advice would be stale)."""
    d = fr.decision
    if d.controller == PERFORMANT and not d.shadow:
        return "-"
    p = d.planner
    if p is not None and p.done and p.controller is not None:
        q = " ".join(f"{CONTROLLER_NAMES[i] if i < 2 else i} {v:+.2f}"
                     for i, v in enumerate(p.q_values))
        return f"{CONTROLLER_NAMES[min(p.controller, 1)]} @{fr.t_s:.0f}s Q {q}"
    if d.reason.value == "planning":
        return "searching"
    return previous


def gif_palette(pil: Any, images: list[Any]) -> Any:
    """A 256-colour palette image: :data:`RESERVED_RGB` exactly, then the colours an
    adaptive quantisation of a few frames picks for the rest (the road, the camera)."""
    sample = images[:: max(len(images) // 6, 1)][:6]
    strip = pil.new("RGB", (sum(im.width for im in sample), max(im.height for im in sample)))
    x = 0
    for im in sample:
        strip.paste(im, (x, 0))
        x += im.width
    rest = 256 - len(RESERVED_RGB)
    adaptive = strip.quantize(colors=rest).getpalette()[: 3 * rest]
    flat = [c for rgb in RESERVED_RGB for c in rgb] + list(adaptive)
    flat += [0] * (768 - len(flat))
    pal = pil.new("P", (1, 1))
    pal.putpalette(flat)
    return pal


def run_demo(route: str, config: str, fault: str, seed: int,
             weather: tuple[float, float, float], gif: str, every: int,
             models_dir: str | None, records: str | None = None, mcap: str | None = None) -> int:
    """One episode, its decision timeline printed; a GIF, decision records (JSON Lines, one
    per step) and their MCAP export when asked for. Returns an exit code."""
    with tempfile.TemporaryDirectory() as tmp:
        path = records or (str(Path(tmp) / "records.jsonl") if mcap else None)
        frames: list[tuple[float, bytes]] | None = [] if mcap else None
        code = _drive(route, config, fault, seed, weather, gif, every, models_dir, path,
                      frames)
        if mcap and path:
            from rta_sdk.adapters import export_records

            # the records, and the camera frame of every step on /rta/camera
            code = max(code, export_records(path, mcap, "rta sim demo", images=frames or ()))
    return code


def png(image: np.ndarray) -> bytes:
    """A camera frame (H x W x 3, uint8) as PNG bytes."""
    import io

    from rta_sdk._errors import require_extra

    pil: Any = require_extra("PIL.Image", "plot")
    buf = io.BytesIO()
    pil.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _drive(route: str, config: str, fault: str, seed: int,
           weather: tuple[float, float, float], gif: str, every: int,
           models_dir: str | None, records: str | None,
           frames: list[tuple[float, bytes]] | None = None) -> int:
    overrides: tuple[tuple[str, Any], ...] = ()
    if records:  # the arbiter's own writer: one record per step, closed with the arbiter
        overrides = (("records", {"path": records, "every_step": True, "mode": "truncate"}),)
    spec = EpisodeSpec(config=config, fault=fault, seed=seed, route=route, start_weather=weather,
                       overrides=overrides)
    ep = Episode(spec, models_for(models_dir))
    anim = Animator(every) if gif else None
    last = {"controller": "", "shadow": None, "reason": ""}
    fams = ", ".join(s.family for s in ep.route.segments)
    print(f"rta sim demo: {config} on {ep.route.name} ({fams}), fault mode {fault}, seed {seed}")
    print(f"{'t [s]':>7} {'seg':>3} {'events':<18} {'in charge':<9} {'shadow':<8} "
          "reason / detail")

    camera = {"dropouts": 0, "missing": False}

    def on_step(fr: Frame) -> None:
        d = fr.decision
        if (fr.image is None) and not camera["missing"]:
            camera["dropouts"] += 1
        camera["missing"] = fr.image is None
        changed = (d.controller != last["controller"] or d.shadow != last["shadow"]
                   or d.switched or (d.reason.value != last["reason"] and d.reason.value not in
                                     ("no-event", "keep", "planning")))
        if changed:
            crit = [f"{n} {a.verdict.name} ({a.detail})" for n, a in fr.verdicts.items()
                    if a.verdict.name != "OK"]
            extra = d.detail or "; ".join(crit)
            if d.planner is not None and d.planner.done and d.reason.value.startswith(
                    ("planner", "reverse", "domain")):
                q = ", ".join(f"{CONTROLLER_NAMES[i] if i < 2 else i} {v:+.3f}"
                              for i, v in enumerate(d.planner.q_values))
                extra = (f"planner: {'learned' if d.planner.controller == 0 else 'idm'} "
                         f"after {d.planner.iterations} iterations (Q: {q})")
            ev = ",".join(e.value for e in d.events) or "-"
            print(f"{fr.t_s:7.1f} {fr.segment + 1:>3} {ev:<18} {d.controller:<9} "
                  f"{d.shadow or '-':<8} {d.reason.value}{'  ' + extra if extra else ''}")
            last.update(controller=d.controller, shadow=d.shadow, reason=d.reason.value)
        if anim is not None:
            anim(fr)
        if frames is not None and fr.image is not None:
            frames.append((fr.decision.t_s, png(fr.image)))  # at its decision's time

    try:
        res = ep.run(on_step)
    finally:
        if ep.arbiter is not None:
            ep.arbiter.close()  # the records flushed before they are exported
    outcome = "completed" if res.completed else ("collision" if res.collision else "timeout")
    print(f"\n{outcome} in {res.travel_time_s:.1f} s ({res.route_completion * 100:.0f} % of "
          f"{res.route_length_m:.0f} m), {res.forward_switches} forward / "
          f"{res.reverse_switches} reverse switches, learned policy in charge "
          f"{res.performant_share * 100:.0f} % of the time; {res.steps_per_s:.0f} steps/s")
    delays = ", ".join(str(x) for x in res.detection_delays_frames) or "-"
    print(f"camera: {res.faults} lens fault(s) (occlusion, blur, ...), detected after "
          f"{delays} frame(s), {res.missed_faults} missed; {camera['dropouts']} dropout(s) "
          "(frames not delivered: the input freshness check's business)")
    if anim is not None:
        anim.save(gif, frame_ms=int(100 * anim.every / 2))
        print(f"wrote {gif} ({len(anim.images)} frames)", file=sys.stderr)
    return 0

