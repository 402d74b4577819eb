"""The compiled search kernel: the Dynamic Simplex SMDP (and tabular SMDPs) searched in
native code, with the same semantics and random numbers as the interpreted reference.

- :func:`load_kernel` compiles :mod:`rta_sdk._planning._kernel_src` with numba (extra
  ``fast``), caching the machine code on disk, and warms every entry point up once; after
  that the entry points refuse to compile again (a type the warm-up did not see raises
  instead of compiling inside the control loop). Cache location: numba's own rules
  (``NUMBA_CACHE_DIR`` if set, else ``__pycache__`` beside the source, else the user's cache
  directory); where none is writable the kernel is compiled in memory, once per process.
- :class:`KernelScoreTable` is the score table the kernel reads: open addressing over the
  discretised cell (scene and fixed weather, moving-weather cell, traffic level, failures),
  bounded, least-recently-used rows evicted; a miss is filled in Python by one batched
  inference over the cell's neighbourhood.
- :class:`KernelSearch` has the interface of :class:`~rta_sdk._planning.mcts.MCTS`
  (``set_root``, ``run``, ``search``) and returns the same :class:`SearchResult`.

With the system clock the kernel reads the monotonic clock itself and checks the deadline
before each iteration, as the reference does; a table fill is started only when the
measured fill time still fits before the deadline. With any other clock the deadline is
checked in Python before each iteration through that clock (exactly the reference's
reads), so fake clocks behave identically.
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import numpy as np

from .._clock import SYSTEM_CLOCK, Clock, Deadline, ManualClock, MonotonicClock
from .._config import RewardConfig
from .._errors import ConfigError, PlannerError, require_extra
from . import _kernel_src as kn
from .ds_model import DynamicSimplexSMDP, FeatureNames, PlanState, ScoreFn, Segment
from .generative import ParametricGenerativeModels
from .mcts import Cancel, SearchOverrides, SearchParams, SearchResult, check_run_limits
from .space import TemporalSpace
from .tabular import TabularSMDP
from .uniforms import Uniforms

if TYPE_CHECKING:
    from typing import Unpack  # 3.11+, for type checkers only

S = TypeVar("S")


@dataclass(frozen=True, slots=True)
class KernelInfo:
    """How the kernel was obtained."""

    name: str  # "numba", or "source" (the uncompiled source: tests only)
    cache: str  # "loaded" (from the on-disk cache), "compiled" (and written), "memory"
    warmup_s: float
    cache_dir: str = ""
    note: str = ""


class Kernel:
    """The kernel's entry points."""

    def __init__(self, fns: dict[str, Callable[..., Any]], info: KernelInfo) -> None:
        self.run: Callable[..., int] = fns["k_run"]
        self.set_root: Callable[..., int] = fns["k_set_root"]
        self.tb_missing: Callable[..., int] = fns["k_tb_missing"]
        self.tb_insert: Callable[..., int] = fns["k_tb_insert"]
        self.tb_evict: Callable[..., int] = fns["k_tb_evict"]
        self.ds_key: Callable[..., int] = fns["k_ds_key"]
        self.now: Callable[..., int] = fns["k_now"]
        self.info = info

    @property
    def name(self) -> str:
        return self.info.name


def source_kernel() -> Kernel:
    """The kernel's source run by the interpreter (slow; for tests without numba)."""
    fns = {n: getattr(kn, n) for n in kn.ENTRY_POINTS}
    return Kernel(fns, KernelInfo("source", "memory", 0.0, note="uncompiled source"))


_LOCK = threading.Lock()
_LOADED: Kernel | None = None
_FAILED: str | None = None


def load_kernel() -> Kernel:
    """The compiled kernel, compiled (or loaded from the cache) and warmed up once per process.

    Raises :class:`MissingExtraError` without numba, :class:`PlannerError` where numba is
    installed but the kernel cannot be built on this platform (the reason is kept: later
    calls fail the same way at once).
    """
    global _LOADED, _FAILED
    with _LOCK:
        if _LOADED is not None:
            return _LOADED
        if _FAILED is not None:
            raise PlannerError(_FAILED)
        numba = require_extra("numba", "fast")
        try:
            _LOADED = _build(numba)
        except Exception as exc:  # any numba/llvm failure: the caller falls back or fails
            _FAILED = f"the numba kernel could not be built: {type(exc).__name__}: {exc}"
            raise PlannerError(_FAILED) from exc
        return _LOADED


def _fresh_source() -> ModuleType:
    """A second module object from the source file: the compiled functions replace its
    globals, the importable ``_kernel_src`` stays plain Python."""
    spec = importlib.util.spec_from_file_location("rta_sdk._planning._kernel_nb", kn.__file__)
    if spec is None or spec.loader is None:
        raise PlannerError(f"cannot load the kernel source {kn.__file__}")
    mod = importlib.util.module_from_spec(spec)
    # numba finds a function's module by name when it writes and reads its cache
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _clock_intrinsic(numba: Any) -> Any:
    """clock_gettime(clock_id) [ns] inside compiled code, by symbol name (cacheable)."""
    import importlib

    from llvmlite import ir
    from numba.extending import intrinsic

    cgutils: Any = importlib.import_module("numba.core.cgutils")  # untyped helpers

    def clock_ns(typingctx: Any, clock_id: Any) -> Any:
        sig = numba.types.int64(clock_id)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            i64, i32 = ir.IntType(64), ir.IntType(32)
            ts_t = ir.LiteralStructType([i64, i64])  # struct timespec on LP64
            fnty = ir.FunctionType(i32, [i32, ts_t.as_pointer()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
            ts = cgutils.alloca_once(builder, ts_t)
            builder.call(fn, [builder.trunc(args[0], i32), ts])
            zero = ir.Constant(i32, 0)
            sec = builder.load(builder.gep(ts, [zero, zero]))
            nsec = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
            return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

        return sig, codegen

    return intrinsic(clock_ns)  # called, not a decorator: numba is untyped


def _build(numba: Any) -> Kernel:
    if sys.platform == "win32" or not hasattr(time, "CLOCK_MONOTONIC"):
        raise PlannerError("the kernel reads clock_gettime(CLOCK_MONOTONIC): not on this platform")
    if ctypes.sizeof(ctypes.c_long) != 8:
        raise PlannerError("the kernel's clock assumes a 64-bit timespec")
    t0 = time.perf_counter()
    mod = _fresh_source()
    mod._monotonic_ns = _clock_intrinsic(numba)  # type: ignore[attr-defined]
    names = [n for n in kn.KERNELS if n != "_monotonic_ns"]
    note = ""

    def jit(cache: bool) -> dict[str, Any]:
        out = {}
        for n in names:
            opts: dict[str, Any] = {"cache": cache, "error_model": "numpy"}
            if n in kn.INLINE:
                opts["inline"] = "always"
            if n not in kn.ALLOCATING:
                # numba's reference counting brackets every call that passes an array with
                # atomic increments that LLVM does not remove: ~40x on the small helpers of
                # the hot path. These functions allocate nothing, so they need none.
                opts["_nrt"] = False
            out[n] = numba.njit(**opts)(getattr(mod, n))
        return out

    try:
        jitted = jit(True)
        cached = True
    except RuntimeError:  # numba found no writable cache location: compile in memory
        jitted = jit(False)
        cached = False
        note = "no writable numba cache (set NUMBA_CACHE_DIR to cache); compiled in memory"
    for n, f in jitted.items():
        setattr(mod, n, f)
    fns = {n: jitted[n] for n in kn.ENTRY_POINTS}
    provisional = Kernel(fns, KernelInfo("numba", "memory", 0.0))
    _warm_up(provisional)
    for n in kn.ENTRY_POINTS:
        fns[n].disable_compile()  # a new type signature now raises instead of compiling
    hits = sum(sum(fns[n].stats.cache_hits.values()) for n in kn.ENTRY_POINTS)
    cache_dir = ""
    if cached:
        impl = getattr(fns["k_run"], "_cache", None)
        cache_dir = str(getattr(impl, "cache_path", ""))
    state = "memory" if not cached else ("loaded" if hits else "compiled")
    return Kernel(
        fns, KernelInfo("numba", state, time.perf_counter() - t0, cache_dir=cache_dir, note=note)
    )


def _warm_up(kernel: Kernel) -> None:
    """Run every entry point once with the types the planner uses."""
    from .._surrogate.table import TableSurrogate
    from .._types import Scores

    names = FeatureNames(("s",), ("w0", "w1"), "d", ("f0", "f1"))
    sur = TableSurrogate([], {}, {}, [Scores(0.6, 0.05), Scores(0.4, 0.01)])
    gen = ParametricGenerativeModels(weather_low=(0.0, 0.0), weather_high=(20.0, 20.0))
    scores = ScoreFn(sur, names)
    model = DynamicSimplexSMDP(
        [Segment((0.0,), 30.0)] * 2, scores, gen, RewardConfig(), (6.0, 4.0), horizon=2
    )
    table = KernelScoreTable(kernel, model, max_cells=4096, max_fill_rows=64)
    ks: KernelSearch[PlanState] = KernelSearch(model, kernel=kernel, table=table, max_nodes=64)
    root = PlanState(0, 10.0, (10.0, 10.0), 1.0, 1, (0, 0), False, 0, 5.0)
    ks.search(root, max_iterations=50, actions=(0, 1))
    ks.set_root(root, (0, 1))
    ks.run(budget_ms=0.2)
    table.evict(8)
    tab = TabularSMDP([[[(1.0, 1, 1.0, 1.0, False)]], [[(1.0, 0, 0.0, 1.0, True)]]])
    KernelSearch[int](tab, kernel=kernel, max_nodes=8).search(0, max_iterations=5)


@dataclass(frozen=True, slots=True)
class Candidates:
    """Cells to fill, in priority order: region, failure mask, moving-weather lattice
    indices [N, M], traffic level, weather cell id and table key per row."""

    region: np.ndarray
    fmask: np.ndarray
    cells: np.ndarray
    levels: np.ndarray
    wid: np.ndarray
    keys: np.ndarray

    def __getitem__(self, sl: slice) -> Candidates:
        return Candidates(
            self.region[sl], self.fmask[sl], self.cells[sl], self.levels[sl], self.wid[sl],
            self.keys[sl],
        )

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    @staticmethod
    def join(a: Candidates, b: Candidates) -> Candidates:
        return Candidates(
            *(np.concatenate([x, y]) for x, y in zip(
                (a.region, a.fmask, a.cells, a.levels, a.wid, a.keys),
                (b.region, b.fmask, b.cells, b.levels, b.wid, b.keys),
            ))
        )


def _pow2(n: int) -> int:
    return 1 << max(int(n) - 1, 1).bit_length()


class KernelScoreTable:
    """The kernel's bounded score table for one surrogate, shared by the searches of a
    planner across decisions (a warm table is the next decision's fast path).

    A cell is (region, moving-weather cell, traffic level, failures with the alarm folded
    in); a region is a scene's structural features with the values of the temporal
    features that do not move. :meth:`fill` infers a list of candidate cells (the search
    builds it: the missing cell's neighbourhood, then its root block of
    ``fill_weather_steps`` weather queries) in one batched call, at most ``max_fill_rows``
    rows. At ``max_cells`` rows the least recently used half is evicted.
    """

    MAX_REGIONS = 4096
    RATE_REGIONS = 64  # regions whose alarm rates (one per weather cell) are kept
    UNBATCHED_ROWS = 16  # rows per fill for a surrogate without batches (score() each)
    BLOCK_PAIRS = 32_768  # (weather cell, traffic level) pairs around a root at most

    def __init__(
        self,
        kernel: Kernel,
        model: DynamicSimplexSMDP,
        *,
        max_cells: int = 131_072,
        fill_weather_steps: int = 4,
        max_fill_rows: int = 8192,
    ) -> None:
        if max_cells < 2:
            raise ConfigError(f"max_score_cells: must be >= 2, got {max_cells}")
        if fill_weather_steps < 0:
            raise ConfigError(f"fill_weather_steps: must be >= 0, got {fill_weather_steps}")
        if max_fill_rows < 1:
            raise ConfigError(f"max_fill_rows: must be >= 1, got {max_fill_rows}")
        self.kernel = kernel
        self.scores: ScoreFn = model.scores
        self.params: ParametricGenerativeModels = model.params
        self.space: TemporalSpace = model.space
        self.k = model.k
        self.n_fail = model.n_fail
        sp = self.space
        n_t = len(model.scores.names.temporal)
        self.moving = tuple(j for j in sp.moving if j < n_t)
        self.static = tuple(j for j in range(n_t) if j not in self.moving)
        self.n_temporal = n_t
        self.wgeo = np.asarray(
            [(sp.levels[j], sp.moves[j], j) for j in self.moving], dtype=np.int64
        ).reshape(len(self.moving), 3)
        self.nw = int(np.prod([sp.levels[j] for j in self.moving], dtype=np.float64))
        self.nt = sp.traffic_levels
        span = float(self.MAX_REGIONS) * self.nw * self.nt * 2.0**self.n_fail
        if span >= 2.0**62:
            raise ConfigError(
                f"the kernel's cell index does not fit 64 bits ({self.nw} weather cells x "
                f"{self.nt} traffic levels x 2^{self.n_fail} failure states): use "
                "planning.kernel = 'python'"
            )
        self.max_cells = int(max_cells)
        # the root block: weather within this many queries of the root (fewer where the
        # moving features are many: at most BLOCK_PAIRS pairs), every traffic level
        rw = int(fill_weather_steps)
        while rw > 0 and (2 * rw + 1) ** len(self.moving) * self.nt > self.BLOCK_PAIRS:
            rw -= 1
        self.fill_weather_steps = rw
        self.fill_traffic_steps = self.nt - 1  # all levels: visits spread over the range
        self.near_weather_steps = 1 if 3 ** len(self.moving) * self.nt <= self.BLOCK_PAIRS else 0
        self.near_traffic_steps = self.nt - 1
        # rows of a missing cell's neighbourhood: the least a fill infers
        self.near_rows = (
            min(3 ** len(self.moving), self.nw) if self.near_weather_steps else 1
        ) * self.nt
        self.max_fill_rows = int(max_fill_rows)
        self.kr = np.full((_pow2(2 * self.max_cells), 2), -1, dtype=np.int64)
        # np.full writes every page now: the memory is committed when the planner is
        # built, not page by page (a fault each) inside searches
        self.f = np.full((self.max_cells, 2 * self.k + 1), 0.0, dtype=np.float64)
        self.st = np.full(self.max_cells, 0, dtype=np.int64)
        self.tbs = np.zeros(2, dtype=np.int64)  # rows used, rows evicted
        self.stamp = 0
        self.epoch = 0  # counts clears; region ids of an earlier epoch are void
        self._regions: dict[tuple[tuple[float, ...], tuple[float, ...]], int] = {}
        self._region_list: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
        self.fills = 0
        self.fill_rows = 0
        self.fill_ns_ema = 0.0
        self._timings: list[tuple[int, float]] = []  # (rows, ns) of recent fills
        self._rates: dict[int, np.ndarray] = {}  # region -> rate per weather cell (nan: none)
        self._pair_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._top = np.asarray([sp.levels[j] - 1 for j in self.moving], dtype=np.int64)
        self._low = np.asarray([sp.low[j] for j in self.moving], dtype=np.float64)
        strides = [1] * len(self.moving)
        for m in range(len(self.moving) - 2, -1, -1):
            strides[m] = strides[m + 1] * sp.levels[self.moving[m + 1]]
        self._strides = np.asarray(strides, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.tbs[0])

    @property
    def evicted(self) -> int:
        return int(self.tbs[1])

    def _pairs(self, rw: int, rt: int) -> tuple[np.ndarray, np.ndarray]:
        """(weather offsets [P, M] in lattice steps, traffic offsets [P]) around a cell,
        nearest first: weather queries (each moves a feature by ``moves`` steps) plus
        traffic steps (one per transition)."""
        hit = self._pair_cache.get((rw, rt))
        if hit is not None:
            return hit
        m = len(self.moving)
        moves = np.asarray([self.space.moves[j] for j in self.moving], dtype=np.int64)
        grid = np.indices((2 * rw + 1,) * m + (2 * rt + 1,)).reshape(m + 1, -1).T - np.asarray(
            [rw] * m + [rt]
        )
        q, dt = grid[:, :m], grid[:, m]
        dist = np.abs(q).sum(axis=1) + np.abs(dt)
        cheb = np.maximum(np.abs(q).max(axis=1, initial=0), np.abs(dt))
        order = np.lexsort((*(grid[:, c] for c in range(m, -1, -1)), cheb, dist))
        out = (np.ascontiguousarray(q[order] * moves), np.ascontiguousarray(dt[order]))
        self._pair_cache[(rw, rt)] = out
        return out

    def candidates(
        self,
        wcell: int,
        traffic: int,
        combos: Sequence[tuple[int, int]],
        weather_steps: int,
        traffic_steps: int,
        penalty: Sequence[int] | None = None,
    ) -> Candidates:
        """Cells near (``wcell``, ``traffic``) for each (region, failure mask) of
        ``combos``, nearest first (a combo's ``penalty`` counts as that much more distance;
        at one distance, in the order of ``combos``)."""
        offs, dts = self._pairs(weather_steps, traffic_steps)
        center = np.asarray(self.decode(wcell), dtype=np.int64)
        cells = np.clip(center + offs, 0, self._top)
        lv = np.clip(traffic + dts, 0, self.nt - 1)
        wid = cells @ self._strides
        # clipping at the lattice's edges repeats pairs: keep each first (nearest) one
        _, first = np.unique(wid * self.nt + lv, return_index=True)
        first.sort()
        cells, lv, wid = cells[first], lv[first], wid[first]
        nc, npair = len(combos), len(first)
        reg = np.repeat(np.asarray([c[0] for c in combos], dtype=np.int64)[None, :], npair, 0)
        fm = np.repeat(np.asarray([c[1] for c in combos], dtype=np.int64)[None, :], npair, 0)
        pi = np.repeat(np.arange(npair, dtype=np.int64)[:, None], nc, 1)
        reg, fm, pi = reg.ravel(), fm.ravel(), pi.ravel()  # pair-major: nearest first
        keys = ((reg * self.nw + wid[pi]) * self.nt + lv[pi]) * (1 << self.n_fail) + fm
        if penalty is not None and any(penalty):
            moves = np.asarray([self.space.moves[j] for j in self.moving], dtype=np.int64)
            dist = (np.abs(offs[first]) // np.maximum(moves, 1)).sum(axis=1) + np.abs(dts[first])
            pen = np.repeat(np.asarray(penalty, dtype=np.int64)[None, :], npair, 0).ravel()
            order = np.argsort(dist[pi] + pen, kind="stable")
            reg, fm, pi, keys = reg[order], fm[order], pi[order], keys[order]
        return Candidates(reg, fm, cells[pi], lv[pi], wid[pi], keys)

    def fill(self, cand: Candidates, budget: int | None = None) -> int:
        """Infer the candidates not in the table yet (at most ``budget``, default
        ``max_fill_rows``) in one batched call; returns the rows inferred."""
        t0 = time.perf_counter_ns()
        limit = self.max_fill_rows if budget is None else budget
        if not self.scores.batched:
            # one score() call per row: the nearest few candidates only
            limit = min(limit, self.UNBATCHED_ROWS)
        miss = np.zeros(cand.keys.shape[0], dtype=np.int64)
        if limit <= 0 or self.kernel.tb_missing(self.kr, cand.keys, miss) == 0:
            return 0
        # (a key listed twice is inferred twice and inserted once: harmless, and rare)
        sel = np.flatnonzero(miss)[:limit]
        n = len(sel)
        # rows grouped by (region, failure mask): one feature block each
        order = np.lexsort((cand.fmask[sel], cand.region[sel]))
        sel = sel[order]
        Xs, rates_all = [], []
        reg_s, fm_s = cand.region[sel], cand.fmask[sel]
        bounds = np.flatnonzero((np.diff(reg_s) != 0) | (np.diff(fm_s) != 0)) + 1
        for part in np.split(np.arange(n), bounds):
            idx = sel[part]
            region, fmask = int(cand.region[idx[0]]), int(cand.fmask[idx[0]])
            structural, static = self._region_list[region]
            W = np.tile(self._static_row(static), (len(idx), 1))
            if len(self.moving):
                W[:, list(self.moving)] = self._low + cand.cells[idx] * self.space.step
            T = self.space.traffic_low + cand.levels[idx].astype(np.float64)
            fails = [float((fmask >> c) & 1) for c in range(self.n_fail)]
            Xs.append(self.scores.feature_rows(structural, fails, W, T))
            # the alarm rate depends on the weather cell and the scene only: once per cell
            known = self._rates.get(region)
            if known is None:
                if len(self._rates) >= self.RATE_REGIONS:
                    self._rates.clear()
                known = self._rates[region] = np.full(self.nw, np.nan)
            wid = cand.wid[idx]
            rate = known[wid]
            new = np.isnan(rate)
            if new.any():
                uw, first_w = np.unique(wid[new], return_index=True)
                rows_new = np.flatnonzero(new)[first_w]
                known[uw] = [
                    self.params.alarm_rate(tuple(W[i].tolist()), structural)
                    for i in rows_new.tolist()
                ]
                rate = known[wid]
            rates_all.append(rate)
        perf, col = self.scores.score_rows(np.concatenate(Xs) if len(Xs) > 1 else Xs[0])
        vals = np.empty((n, 2 * self.k + 1), dtype=np.float64)
        vals[:, : self.k] = perf
        vals[:, self.k : 2 * self.k] = col
        vals[:, 2 * self.k] = np.concatenate(rates_all)
        if int(self.tbs[0]) + n > self.max_cells:
            # least recently used half out (at least room for this fill)
            self.evict(max(min(self.max_cells // 2, self.max_cells - n), 0))
        self.kernel.tb_insert(
            self.kr, self.f, self.st, self.tbs, np.ascontiguousarray(cand.keys[sel]), vals,
            self.stamp,
        )
        self.fills += 1
        self.fill_rows += n
        dt = float(time.perf_counter_ns() - t0)
        self.fill_ns_ema = dt if self.fills == 1 else 0.8 * self.fill_ns_ema + 0.2 * dt
        self._timings.append((n, dt))
        if len(self._timings) > 32:
            del self._timings[0]
        return n

    def fill_cost_ns(self) -> tuple[float, float]:
        """(fixed [ns], per row [ns]) of a fill, fitted to the recent fills; (0, 0) before
        any."""
        if not self._timings:
            return 0.0, 0.0
        n = np.asarray([t[0] for t in self._timings], dtype=np.float64)
        dt = np.asarray([t[1] for t in self._timings], dtype=np.float64)
        if len(n) >= 3 and n.max() > 2 * n.min():
            b, a = np.polyfit(n, dt, 1)
            if b > 0:
                return max(float(a), 0.0), float(b)
        return 0.0, float(dt.sum() / max(n.sum(), 1.0))  # all cost per row: conservative

    def rows_within(self, ns: float) -> int:
        """Rows a fill can infer in ``ns`` nanoseconds, by the measured fill cost (with a
        margin); unbounded before the first fill."""
        a, b = self.fill_cost_ns()
        if b <= 0:
            return self.max_fill_rows
        return max(int((0.8 * ns - a) / b), 0)

    def region(self, structural: tuple[float, ...], static: tuple[float, ...]) -> int:
        """Id of a scene with the fixed temporal values ``static`` (registered on first use).

        Beyond ``MAX_REGIONS`` regions the table starts again empty (a new epoch)."""
        key = (structural, static)
        rid = self._regions.get(key)
        if rid is not None:
            return rid
        if len(self._region_list) >= self.MAX_REGIONS:
            self.clear()
        rid = len(self._region_list)
        self._regions[key] = rid
        self._region_list.append(key)
        return rid

    def clear(self) -> None:
        self.kr[:] = -1
        self.tbs[1] += self.tbs[0]
        self.tbs[0] = 0
        self._regions.clear()
        self._region_list.clear()
        self._rates.clear()
        self.epoch += 1

    def evict(self, keep: int) -> None:
        self.kernel.tb_evict(self.kr, self.f, self.st, self.tbs, int(keep))

    def temporal_values(self, static: tuple[float, ...], cell: Sequence[int]) -> list[float]:
        out = [0.0] * self.n_temporal
        for j, v in zip(self.static, static):
            out[j] = v
        for j, k in zip(self.moving, cell):
            out[j] = self.space.value(j, k)
        return out

    def decode(self, wcell: int) -> list[int]:
        idx = [0] * len(self.moving)
        for m in range(len(self.moving) - 1, -1, -1):
            lv = int(self.wgeo[m, 0])
            idx[m] = wcell % lv
            wcell //= lv
        return idx

    def _static_row(self, static: tuple[float, ...]) -> np.ndarray:
        row = np.zeros(self.n_temporal, dtype=np.float64)
        for j, v in zip(self.static, static):
            row[j] = v
        return row

    def warm(self) -> None:
        """One inference in each batch shape a fill can take (onnxruntime plans its memory
        for a new input shape on first use: done here, not inside a search)."""
        sch = self.scores.schema
        if sch is None or not self.scores.batched:
            return
        temporal = [sch[x].low if x in sch else 0.0 for x in self.scores.names.temporal]
        structural = [sch[x].low if x in sch else 0.0 for x in self.scores.names.structural]
        shapes = sorted({ScoreFn.batch_shape(n) for n in range(1, self.max_fill_rows + 1, 16)}
                        | {ScoreFn.batch_shape(self.max_fill_rows)})
        for n in shapes:
            W = np.tile(np.asarray(temporal, dtype=np.float64), (n, 1))
            X = self.scores.feature_rows(
                structural, [0.0] * self.n_fail, W, np.full(n, self.space.traffic_low)
            )
            self.scores.predict(X)
        # the cost of an inference, measured now (a small and the largest batch, twice each:
        # the second of each is timed), so that the first fill inside a deadline is sized by
        # a measurement rather than unbounded
        for n in (shapes[0], shapes[-1]):
            W = np.tile(np.asarray(temporal, dtype=np.float64), (n, 1))
            X = self.scores.feature_rows(
                structural, [0.0] * self.n_fail, W, np.full(n, self.space.traffic_low)
            )
            self.scores.predict(X)
            t0 = time.perf_counter_ns()
            self.scores.predict(X)
            self._timings.append((n, float(time.perf_counter_ns() - t0)))

    def root_cell(self, state: PlanState) -> tuple[int, int, int, tuple[float, ...]]:
        """(weather cell, traffic level index, failure mask, fixed temporal values) of a
        state: where a search from it reads the table first."""
        sp = self.space
        wcell = 0
        for m, j in enumerate(self.moving):
            wcell = wcell * int(self.wgeo[m, 0]) + sp.index(j, state.temporal[j])
        fmask = sum(1 << c for c, f in enumerate(state.failures) if f)
        static = tuple(sp.value(j, sp.index(j, state.temporal[j])) for j in self.static)
        return wcell, sp.traffic_index(state.traffic), fmask, static

    def root_block(
        self,
        regions: Sequence[int],
        wcell: int,
        traffic: int,
        fmask: int,
        alarm: bool,
        alarm_component: int,
        alarm_penalty: int,
    ) -> Candidates:
        """The block a search from a root reads first: every scene of ``regions`` (in order,
        repeats dropped), both alarm states (the other one counted ``alarm_penalty`` steps
        farther), the weather within ``fill_weather_steps`` queries and every traffic level;
        nearest first."""
        flip = (1 << alarm_component) if self.n_fail > 0 else 0
        fm = fmask | (flip if alarm else 0)
        regs = list(dict.fromkeys(int(r) for r in regions))
        combos = [(r, fm) for r in regs] + ([(r, fm ^ flip) for r in regs] if flip else [])
        penalty = [0] * len(regs) + ([alarm_penalty] * len(regs) if flip else [])
        return self.candidates(
            wcell, traffic, combos, self.fill_weather_steps, self.fill_traffic_steps, penalty
        )


_EMPTY_I1 = np.zeros(1, dtype=np.int64)
_EMPTY_F1 = np.zeros(1, dtype=np.float64)


class KernelSearch(Generic[S]):
    """UCT in the compiled kernel for a :class:`DynamicSimplexSMDP` (parametric generative
    models) or a :class:`TabularSMDP`; the interface of :class:`MCTS`."""

    ALARM_PENALTY = 2  # the root block's other alarm state: as if this much farther

    def __init__(
        self,
        model: DynamicSimplexSMDP | TabularSMDP,
        *,
        kernel: Kernel | None = None,
        table: KernelScoreTable | None = None,
        params: SearchParams | None = None,
        seed: int = 0,
        clock: Clock = SYSTEM_CLOCK,
        **overrides: Unpack[SearchOverrides],
    ) -> None:
        p = SearchParams.resolve(params, overrides)
        self.params = p
        max_depth, max_nodes, tau = p.max_depth, p.max_nodes, p.time_discount_tau_s
        self.kernel = kernel if kernel is not None else load_kernel()
        self.model = model
        self.clock = clock
        self.rng = np.random.default_rng(seed)
        self.max_depth = max_depth
        self._frozen = isinstance(clock, ManualClock) and clock.autojump_ns == 0
        self._own_clock = isinstance(clock, MonotonicClock)
        ip = np.zeros(kn.N_IP, dtype=np.int64)
        fp = np.zeros(kn.N_FP, dtype=np.float64)
        ip[kn.IP_MAXD] = max_depth
        ip[kn.IP_NORM] = 1 if p.normalise == "minmax" else 0
        ip[kn.IP_MAXN] = max_nodes
        ip[kn.IP_USETAU] = 1 if tau is not None else 0
        ip[kn.IP_CLOCK] = getattr(time, "CLOCK_MONOTONIC", 1)
        fp[kn.FP_C] = p.c_uct
        fp[kn.FP_GAMMA] = p.gamma
        fp[kn.FP_TAU] = tau or 1.0
        self.ip, self.fp = ip, fp
        self.table: KernelScoreTable | None
        if isinstance(model, DynamicSimplexSMDP):
            self._setup_ds(model, table)
            per_step = model.draws + 1
        elif isinstance(model, TabularSMDP):
            self._setup_tabular(model)
            per_step = 2
        else:
            raise ConfigError(
                "the kernel searches the Dynamic Simplex SMDP or a TabularSMDP; "
                f"use MCTS for {type(model).__name__}"
            )
        k = int(ip[kn.IP_K])
        # uniform blocks: the stream of Uniforms; enough blocks ready for one iteration
        block = Uniforms.BLOCK
        max_take = max(per_step - 1, 1)
        need = max(1, math.ceil(max_depth * per_step / (block - max_take + 1)))
        ip[kn.IP_NEED] = need
        self.ubuf = np.zeros((need + 1, block), dtype=np.float64)
        self.ust = np.zeros(2 + need + 1, dtype=np.int64)
        self.ust[1] = block  # the current block is spent: the first draw starts the next
        # written through now (np.full): committed memory, no page faults inside a search
        self.nd_i = np.full((max_nodes, kn.NC_NA + 2 * k), 0, dtype=np.int64)
        self.nd_q = np.full((max_nodes, k), 0.0, dtype=np.float64)
        self.ch = np.full((_pow2(2 * max_nodes), 4), 0, dtype=np.int64)
        self.st = np.zeros(kn.N_ST, dtype=np.int64)
        self.sf = np.zeros(kn.N_SF, dtype=np.float64)
        self.sf[kn.SF_QMIN], self.sf[kn.SF_QMAX] = math.inf, -math.inf
        self._rsi = np.zeros(1, dtype=np.int64)
        self._rsv = np.zeros(2, dtype=np.float64)
        # the kernel's work space (its hot path allocates nothing)
        self._wS = np.zeros((2, 1), dtype=np.int64)
        self._wV = np.zeros((2, 2), dtype=np.float64)
        self._wpn = np.zeros(max_depth, dtype=np.int64)
        self._wpi = np.zeros(max_depth, dtype=np.int64)
        self._wpr = np.zeros(max_depth, dtype=np.float64)
        self._wpd = np.zeros(max_depth, dtype=np.float64)
        self._wsaved = np.zeros(self.ust.shape[0], dtype=np.int64)
        self._root_set = False
        self._static: tuple[float, ...] = ()
        self._epoch = -1
        self.fills = 0
        self._block: Candidates | None = None
        self._block_epoch = -1
        self._cursor = 0

    # -- set-up ---------------------------------------------------------------------------
    def _setup_ds(self, m: DynamicSimplexSMDP, table: KernelScoreTable | None) -> None:
        if not m.parametric:
            raise ConfigError(
                "the kernel samples the parametric generative models only "
                f"(got {type(m.gen).__name__}): use MCTS"
            )
        self.table = table if table is not None else KernelScoreTable(self.kernel, m)
        if self.table.k != m.k or self.table.space != m.space:
            raise ConfigError("the score table was built for another model")
        # one iteration may miss at every step: the table must hold what one iteration
        # reads (the eviction keeps the newest half), or filling would evict it again
        need = 2 * (self.max_depth + self.table.max_fill_rows)
        if self.table.max_cells < need:
            raise ConfigError(
                f"max_score_cells = {self.table.max_cells} is too small for max_depth = "
                f"{self.max_depth} and max_fill_rows = {self.table.max_fill_rows}: needs at "
                f"least 2 x (max_depth + max_fill_rows) = {need}"
            )
        ip, fp, w = self.ip, self.fp, m.weights
        ip[kn.IP_KIND] = kn.KIND_DS
        ip[kn.IP_K] = m.k
        ip[kn.IP_NFAIL] = m.n_fail
        ip[kn.IP_ALARMC] = m.alarm_component
        ip[kn.IP_H] = m.horizon
        ip[kn.IP_NT] = self.table.nt
        ip[kn.IP_MAXSW] = w.max_switches
        ip[kn.IP_DRAWS] = m.draws
        ip[kn.IP_NMOVE] = len(self.table.moving)
        ip[kn.IP_NW] = self.table.nw
        fp[kn.FP_TAUQ] = m.tau_q
        fp[kn.FP_A1], fp[kn.FP_A2], fp[kn.FP_A3] = w.a1, w.a2, w.a3
        fp[kn.FP_ALARM_MEAN] = m.params.alarm_mean_duration_s
        fp[kn.FP_INV_SHAPE] = 1.0 / m.params.weibull_shape
        self.vmax = np.asarray(m.vmax, dtype=np.float64)
        self.wb = np.asarray(m.wb_scale, dtype=np.float64)
        self.wgeo = np.ascontiguousarray(self.table.wgeo)
        self.seg_len = np.asarray([s.length_m for s in m.route], dtype=np.float64)
        self.seg_reg = np.zeros(len(m.route), dtype=np.int64)
        self.tab_sa = np.zeros((1, 1, 2), dtype=np.int64)
        self.tab_oi = np.zeros((1, 2), dtype=np.int64)
        self.tab_of = np.zeros((1, 3), dtype=np.float64)
        self.tab_nact = _EMPTY_I1
        self.kr, self.tf, self.tst = self.table.kr, self.table.f, self.table.st

    def _setup_tabular(self, m: TabularSMDP) -> None:
        self.table = None
        ip = self.ip
        ip[kn.IP_KIND] = kn.KIND_TABULAR
        widest = max(len(m.actions(s)) for s in range(m.n_states))
        ip[kn.IP_K] = widest
        sa = np.zeros((m.n_states, widest, 2), dtype=np.int64)
        oi: list[tuple[int, int]] = []
        of: list[tuple[float, float, float]] = []
        for s in range(m.n_states):
            for a, cell in enumerate(m.outcomes[s]):
                sa[s, a, 0] = len(oi)
                sa[s, a, 1] = len(cell)
                for (_, nxt, r, dur, term), cum in zip(cell, m.cumulative[s][a]):
                    oi.append((nxt, 1 if term else 0))
                    of.append((cum, r, dur))
        self.tab_sa = sa
        self.tab_oi = np.asarray(oi, dtype=np.int64).reshape(len(oi), 2)
        self.tab_of = np.asarray(of, dtype=np.float64).reshape(len(of), 3)
        self.tab_nact = np.asarray(
            [len(m.actions(s)) for s in range(m.n_states)], dtype=np.int64
        )
        self.vmax, self.wb = _EMPTY_F1, _EMPTY_F1
        self.wgeo = np.zeros((0, 3), dtype=np.int64)
        self.seg_len, self.seg_reg = _EMPTY_F1, _EMPTY_I1
        self.kr = np.full((2, 2), -1, dtype=np.int64)
        self.tf = np.zeros((1, 1), dtype=np.float64)
        self.tst = _EMPTY_I1.copy()

    def reseed(self, seed: int) -> None:
        """A new random stream from ``seed`` (what a new search with that seed would draw);
        the next :meth:`search` starts a fresh tree in the same arena."""
        self.rng = np.random.default_rng(seed)
        self.ust[:] = 0
        self.ust[1] = self.ubuf.shape[1]

    def retarget(self, model: DynamicSimplexSMDP, seed: int) -> None:
        """Search ``model`` (the route ahead changed) with this arena and score table: a
        fresh tree and random stream from ``seed``, as a new search would have, without
        allocating the arena again."""
        old = self.model
        if not (
            isinstance(model, DynamicSimplexSMDP)
            and isinstance(old, DynamicSimplexSMDP)
            and model.k == old.k
            and model.n_fail == old.n_fail
            and model.space == old.space
            and model.params == old.params
            and model.weights == old.weights
            and model.vmax == old.vmax
            and model.tau_q == old.tau_q
            and model.alarm_component == old.alarm_component
        ):
            raise PlannerError("retarget: the new model differs in more than its route")
        self.model = model
        self.ip[kn.IP_H] = model.horizon
        self.seg_len = np.asarray([s.length_m for s in model.route], dtype=np.float64)
        self.seg_reg = np.zeros(len(model.route), dtype=np.int64)
        self.reseed(seed)
        self.st[kn.ST_USED] = 0
        self._root_set = False
        self._block = None
        self._epoch = -1

    # -- the root -------------------------------------------------------------------------
    def _encode(self, state: object) -> tuple[np.ndarray, np.ndarray, int]:
        m = self.model
        if isinstance(m, TabularSMDP):
            if not (isinstance(state, (int, np.integer)) and 0 <= state < m.n_states):
                raise PlannerError(f"state {state!r} is not in 0..{m.n_states - 1}")
            s = int(state)
            return np.asarray([s], dtype=np.int64), np.zeros(2, dtype=np.float64), s
        if not isinstance(state, PlanState):
            raise PlannerError(f"the DS root must be a PlanState, got {type(state).__name__}")
        tb = self.table
        if tb is None:
            raise PlannerError("no score table")
        sp = tb.space
        n_fail = int(self.ip[kn.IP_NFAIL])
        if len(state.failures) != n_fail or len(state.temporal) != tb.n_temporal:
            raise PlannerError(
                f"root state: {len(state.temporal)} temporal values and {len(state.failures)} "
                f"failure flags, the model has {tb.n_temporal} and {n_fail}"
            )
        if not 0 <= state.scene < int(self.ip[kn.IP_H]):
            raise PlannerError(f"root state: scene {state.scene} is beyond the horizon")
        fmask = sum(1 << c for c, f in enumerate(state.failures) if f)
        si = [
            state.scene,
            sp.traffic_index(state.traffic),
            state.controller,
            fmask,
            1 if state.alarm else 0,
            state.switches,
            state.event,
            *(sp.index(j, state.temporal[j]) for j in tb.moving),
        ]
        rsi = np.asarray(si, dtype=np.int64)
        rsv = np.asarray([state.remaining_m, state.t_q], dtype=np.float64)
        self._static = tuple(sp.value(j, sp.index(j, state.temporal[j])) for j in tb.static)
        self._epoch = -1  # regions are registered for this root's fixed weather
        return rsi, rsv, int(self.kernel.ds_key(self.ip, self.wgeo, rsi.reshape(1, -1)))

    def _sync_regions(self) -> None:
        tb, m = self.table, self.model
        if tb is None or self._epoch == tb.epoch or not isinstance(m, DynamicSimplexSMDP):
            return
        for _ in range(2):  # a second pass if registering started a new epoch
            epoch = tb.epoch
            for i, seg in enumerate(m.route):
                self.seg_reg[i] = tb.region(seg.structural, self._static)
            if tb.epoch == epoch:
                break
        self._epoch = tb.epoch

    def set_root(self, state: S, actions: Sequence[int] | None = None) -> bool:
        """Make ``state`` the root; reuse the subtree when it is a child of the old root
        (the most visited one with the state's key). Returns True when reused."""
        rsi, rsv, key = self._encode(state)
        acts = tuple(actions) if actions is not None else tuple(self.model.actions(state))  # type: ignore[arg-type]  # S is the model's state type
        if not acts:
            raise PlannerError("root state has no actions")
        width = (
            int(self.ip[kn.IP_K])
            if self.ip[kn.IP_KIND] == kn.KIND_DS
            else int(self.tab_nact[int(rsi[0])])
        )
        bad = [a for a in acts if not (isinstance(a, (int, np.integer)) and 0 <= a < width)]
        if bad:
            raise PlannerError(f"root actions {bad} are not in 0..{width - 1}")
        self._rsi, self._rsv = rsi, rsv
        self._block = None  # the root block is built (around this root) on the first miss
        if self._wS.shape[1] != rsi.shape[0]:
            self._wS = np.zeros((2, rsi.shape[0]), dtype=np.int64)
        reused = self.kernel.set_root(
            self.ip, self.nd_i, self.nd_q, self.ch, self.st, self.sf, key,
            np.asarray(acts, dtype=np.int64),
        )
        self._root_set = True
        self._sync_regions()
        return bool(reused)

    @property
    def tree_size(self) -> int:
        return int(self.nd_i[int(self.st[kn.ST_ROOT]), kn.NC_SIZE]) if self._root_set else 0

    # -- searching ------------------------------------------------------------------------
    def search(
        self,
        root: S,
        *,
        budget_ms: float | None = None,
        max_iterations: int | None = None,
        cancel: Cancel | None = None,
        actions: Sequence[int] | None = None,
    ) -> SearchResult[int]:
        """One-shot search from a fresh tree."""
        self.st[kn.ST_USED] = 0
        self.set_root(root, actions)
        return self.run(budget_ms=budget_ms, max_iterations=max_iterations, cancel=cancel)

    def run(
        self,
        *,
        budget_ms: float | None = None,
        max_iterations: int | None = None,
        cancel: Cancel | None = None,
    ) -> SearchResult[int]:
        check_run_limits(budget_ms, max_iterations, cancel)
        if not self._root_set:
            raise PlannerError("run() before set_root()")
        self._sync_regions()
        if self.table is not None:
            self.st[kn.ST_STAMP] = self.table.stamp
        clock = self.clock
        dl = Deadline(clock, budget_ms)
        start, deadline = dl.start_ns, dl.end_ns
        if cancel is None and (deadline is None or self._own_clock or self._frozen):
            it, stopped = self._run_inside(start, deadline, max_iterations)
        else:
            it, stopped = self._run_stepwise(deadline, max_iterations, cancel)
        if self.table is not None:
            self.table.stamp = int(self.st[kn.ST_STAMP])
        elapsed = (clock.now_ns() - start) / 1e6
        return self._result(it, elapsed, stopped)

    def _run_inside(
        self, start: int, deadline: int | None, max_iterations: int | None
    ) -> tuple[int, str]:
        """The kernel checks the deadline itself, on its own monotonic clock."""
        st = self.st
        st[kn.ST_IT] = 0
        st[kn.ST_MAXIT] = -1 if max_iterations is None else max_iterations
        dl = -1
        if deadline is not None and not self._frozen:
            dl = int(self.kernel.now(self.ip)) + (deadline - self.clock.now_ns())
        st[kn.ST_DEADLINE] = dl
        while True:
            status = self._call()
            if status == kn.DONE:
                return int(st[kn.ST_IT]), "iterations"
            if status == kn.DEADLINE:
                return int(st[kn.ST_IT]), "budget"
            if status == kn.REFILL:
                self._refill()
                continue
            budget_rows = None
            if dl >= 0:
                tb = self.table
                assert tb is not None  # only the DS model misses
                rows = tb.rows_within(dl - self.kernel.now(self.ip))
                if st[kn.ST_IT] > 0 and rows < tb.near_rows:
                    # not even the missing cell's neighbourhood would be in before the deadline
                    return int(st[kn.ST_IT]), "budget"
                budget_rows = rows
            self._fill(budget_rows)

    def _run_stepwise(
        self, deadline: int | None, max_iterations: int | None, cancel: Cancel | None
    ) -> tuple[int, str]:
        """One kernel iteration at a time, the deadline read from the injected clock before
        each (the reference's clock reads, for fake and replay clocks)."""
        st = self.st
        it = 0
        while True:
            if cancel is not None and cancel.is_set():
                return it, "cancelled"
            if max_iterations is not None and it >= max_iterations:
                return it, "iterations"
            if deadline is not None and it > 0 and self.clock.now_ns() >= deadline:
                return it, "budget"
            st[kn.ST_IT] = 0
            st[kn.ST_MAXIT] = 1
            st[kn.ST_DEADLINE] = -1
            while True:
                status = self._call()
                if status == kn.DONE:
                    break
                if status == kn.REFILL:
                    self._refill()
                else:
                    self._fill()
            it += 1

    def _call(self) -> int:
        return self.kernel.run(
            self.ip, self.fp, self.vmax, self.wb, self.wgeo, self.seg_len, self.seg_reg,
            self.tab_sa, self.tab_oi, self.tab_of, self.tab_nact, self.nd_i, self.nd_q,
            self.ch, self.kr, self.tf, self.tst, self.ubuf, self.ust, self._rsi, self._rsv,
            self.st, self.sf, self._wS, self._wV, self._wpn, self._wpi, self._wpr, self._wpd,
            self._wsaved,
        )

    def _refill(self) -> None:
        nb = self.ubuf.shape[0]
        c = int(self.ust[0])
        for d in range(1, int(self.ip[kn.IP_NEED]) + 1):
            b = (c + d) % nb
            if self.ust[2 + b] == 0:
                self.rng.random(out=self.ubuf[b])
                self.ust[2 + b] = 1

    def _fill(self, budget_rows: int | None = None) -> None:
        """One bounded fill after a miss: the missing cell's neighbourhood, then the next
        part of the block around the root (every scene of this search, both alarm states,
        the weather within ``fill_weather_steps`` queries and traffic within
        ``fill_traffic_steps`` levels: where nearly every visit falls)."""
        tb = self.table
        assert tb is not None  # only the DS model misses
        st = self.st
        tb.stamp = int(st[kn.ST_STAMP])  # the filled rows belong to the iteration that missed
        near = tb.candidates(
            int(st[kn.ST_MISS_W]), int(st[kn.ST_MISS_T]),
            [(int(st[kn.ST_MISS_REGION]), int(st[kn.ST_MISS_F]))], tb.near_weather_steps,
            tb.near_traffic_steps,
        )
        if self._block is None or self._block_epoch != tb.epoch:
            self._block = self._root_block(tb)
            self._block_epoch = tb.epoch
            self._cursor = 0
        # the missing cell's neighbourhood always (the iteration needs it); the block as
        # far as the deadline allows
        cap = tb.max_fill_rows if budget_rows is None else min(budget_rows, tb.max_fill_rows)
        room = max(cap - len(near), 0)
        part = self._block[self._cursor : self._cursor + room]
        self._cursor += room
        tb.fill(Candidates.join(near, part) if len(part) else near, max(cap, len(near)))
        self.fills += 1

    def _root_block(self, tb: KernelScoreTable) -> Candidates:
        rsi = self._rsi
        wcell = 0
        for m in range(len(tb.moving)):
            wcell = wcell * int(tb.wgeo[m, 0]) + int(rsi[kn.SI_W + m])
        return tb.root_block(
            self.seg_reg[: int(self.ip[kn.IP_H])].tolist(), wcell, int(rsi[kn.SI_TRAFFIC]),
            int(rsi[kn.SI_FAIL]), bool(rsi[kn.SI_ALARM]), int(self.ip[kn.IP_ALARMC]),
            self.ALARM_PENALTY,
        )

    def _result(self, it: int, elapsed: float, stopped: str) -> SearchResult[int]:
        r = int(self.st[kn.ST_ROOT])
        k = int(self.ip[kn.IP_K])
        nact = int(self.nd_i[r, kn.NC_NACT])
        visits = tuple(int(v) for v in self.nd_i[r, kn.NC_NA : kn.NC_NA + nact])
        qs = tuple(float(q) for q in self.nd_q[r, :nact])
        acts = tuple(int(a) for a in self.nd_i[r, kn.NC_NA + k : kn.NC_NA + k + nact])
        best = max(range(nact), key=lambda i: (visits[i], qs[i], -i))
        n = max(int(self.nd_i[r, kn.NC_N]), 1)
        return SearchResult(
            action=acts[best],
            actions=acts,
            policy=tuple(v / n for v in visits),
            q_values=qs,
            visits=visits,
            iterations=it,
            total_iterations=int(self.nd_i[r, kn.NC_N]),
            elapsed_ms=elapsed,
            stopped=stopped,
        )
