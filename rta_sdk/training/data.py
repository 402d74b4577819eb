"""Reading the Dynamic Simplex authors' 17-column segment table (no header).

Columns (shared/data/README.md): 0-3 scene labels, 4-7 weather (cloudiness, precipitation,
precipitation deposits, sun altitude), 8-10 camera failure flags (centre, left, right),
11/12 performant (LBC) normalised speed / collision, 13/14 safety (autopilot) normalised
speed / collision, 15/16 CARLA driving scores.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..artifacts import sha256_file
from ..errors import RtaError

N_COLUMNS = 17
FEATURE_COLUMNS = tuple(range(11))
# per controller in ladder order: (speed column, collision column)
TARGET_COLUMNS = ((11, 12), (13, 14))
CONTROLLER_NAMES = ("performant (LBC)", "safety (CARLA autopilot)")
# speed [m/s] that a normalised speed of 1 stands for, per controller (shared/data/README.md)
SPEED_MAX_MPS = (5.89, 3.72)


class DataError(RtaError, ValueError):
    """A data file that is not in the authors' 17-column format."""


@dataclass(frozen=True, slots=True)
class SegmentTable:
    X: np.ndarray  # (n, 11) float64, schema order
    speed: np.ndarray  # (n, K) normalised speed
    collision: np.ndarray  # (n, K) 0/1
    path: str
    sha256: str

    def subset(self, mask: np.ndarray) -> SegmentTable:
        return SegmentTable(
            self.X[mask], self.speed[mask], self.collision[mask], self.path, self.sha256
        )

    @property
    def groups(self) -> np.ndarray:
        """Condition ids: rows with the same scene labels and weather share a group."""
        _, inv = np.unique(self.X[:, :8], axis=0, return_inverse=True)
        return np.asarray(inv).ravel()


HOLDOUT_SHARE = 0.25


def outcome_rows(X: np.ndarray, share: float = HOLDOUT_SHARE) -> np.ndarray:
    """Rows held out of surrogate training for the simulator's outcomes (a boolean mask).

    A whole condition group (scene labels + weather, columns 0-7) goes to one side, chosen by
    the sha256 of the group's values: deterministic, independent of row order, and the same
    for training (which uses the other rows) and for the simulator.
    """
    out = np.zeros(len(X), dtype=bool)
    cache: dict[bytes, bool] = {}
    for i, row in enumerate(X[:, :8]):
        key = np.asarray(row, dtype=np.float64).tobytes()
        v = cache.get(key)
        if v is None:
            h = int.from_bytes(hashlib.sha256(key).digest()[:8], "big") / 2.0**64
            v = cache[key] = h < share
        out[i] = v
    return out


def read_segments(path: str | Path) -> SegmentTable:
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such file")
    rows: list[list[float]] = []
    with open(p, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            parts = line.strip().split(",")
            if len(parts) != N_COLUMNS:
                raise DataError(
                    f"{p}:{n}: expected {N_COLUMNS} comma-separated columns, got {len(parts)}"
                )
            try:
                vals = [float(x) for x in parts]
            except ValueError as exc:
                raise DataError(f"{p}:{n}: not a number ({exc})") from exc
            if not all(np.isfinite(vals)):
                raise DataError(f"{p}:{n}: non-finite value")
            rows.append(vals)
    if not rows:
        raise DataError(f"{p}: no rows")
    a = np.asarray(rows, dtype=np.float64)
    for k, (_, cc) in enumerate(TARGET_COLUMNS):
        if not np.isin(a[:, cc], (0.0, 1.0)).all():
            raise DataError(f"{p}: column {cc} (collision of controller {k}) must be 0 or 1")
    return SegmentTable(
        X=a[:, list(FEATURE_COLUMNS)],
        speed=a[:, [sc for sc, _ in TARGET_COLUMNS]],
        collision=a[:, [cc for _, cc in TARGET_COLUMNS]],
        path=str(p),
        sha256=sha256_file(p),
    )
