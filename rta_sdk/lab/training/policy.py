"""Behaviour cloning of a driving policy from camera frames (extra ``train``: torch).

Data: ``.npz`` files of demonstrations (``rta sim demos``) with ``frames`` [N, H, W, 3] uint8,
``scalars`` [N, S] float32 (map and odometry inputs), the expert's labels ``accel`` [N]
(m/s^2) and ``lane`` [N] (0 left, 1 keep, 2 right), and ``starts`` [N] (index of the first
frame of each sample's segment, so that a history never reaches into another segment), plus
``history`` (frames per input) and ``scalar_names``.

Model: a small CNN over the stacked history (3 x history channels, 64 x 64) joined with an
MLP over the scalars; two heads, the acceleration (Huber loss, quadratic up to 2 m/s^2, hard
braking weighted x3) and the lane-change logits (cross-entropy, class-weighted: changes are
rare). Validation on 10 % of the segments (a
segment's frames are near-duplicates of each other, so the split is by segment). Seeded,
deterministic algorithms, single-threaded by default. Exported to ONNX (opset 17; inputs
``frames`` [N, 3 history, H, W] float32 in [0, 1] and ``scalars``; outputs ``accel`` [N, 1]
and ``lane_logits`` [N, 3]) and checked against the torch model at export.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rta_sdk._artifacts import sha256_file, write_manifest_entry
from rta_sdk._errors import require_extra

OPSET = 17


def stack_history(frames: np.ndarray, idx: np.ndarray, starts: np.ndarray,
                  history: int) -> np.ndarray:
    """The input histories of samples ``idx``: [len(idx), 3 history, H, W] float32 in [0, 1],
    oldest frame first, repeating a segment's first frame before its start."""
    cols = []
    for k in range(history - 1, -1, -1):
        j = np.maximum(idx - k, starts[idx])
        cols.append(frames[j])
    a = np.concatenate(cols, axis=3).astype(np.float32) / 255.0
    return np.ascontiguousarray(a.transpose(0, 3, 1, 2))


def load_demos(paths: Sequence[str | Path]) -> dict[str, Any]:
    """Concatenate demonstration files (their ``starts`` offset accordingly)."""
    parts: list[dict[str, Any]] = []
    for path in paths:
        with np.load(path, allow_pickle=False) as d:
            parts.append({k: d[k] for k in d.files})
    if not parts:
        raise ValueError("no demonstration files")
    out: dict[str, Any] = {}
    n = 0
    starts = []
    for part in parts:
        starts.append(part["starts"] + n)
        n += len(part["accel"])
    for k in ("frames", "scalars", "accel", "lane"):
        out[k] = np.concatenate([part[k] for part in parts])
    out["starts"] = np.concatenate(starts)
    out["history"] = int(parts[0]["history"])
    out["scalar_names"] = [str(x) for x in parts[0]["scalar_names"]]
    out["files"] = [{"file": Path(p).name, "sha256": sha256_file(p)} for p in paths]
    return out


def _build(torch: Any, history: int, n_scalars: int) -> Any:
    nn = torch.nn

    class Policy(nn.Module):  # type: ignore[misc, name-defined]
        def __init__(self) -> None:
            super().__init__()
            self.conv = nn.Sequential(
                nn.Conv2d(3 * history, 24, 5, 2, 2),
                nn.ReLU(),
                nn.Conv2d(24, 32, 3, 2, 1),
                nn.ReLU(),
                nn.Conv2d(32, 48, 3, 2, 1),
                nn.ReLU(),
                nn.Conv2d(48, 64, 3, 2, 1),
                nn.ReLU(),
                nn.Flatten(),
            )
            self.sc = nn.Sequential(nn.Linear(n_scalars, 32), nn.ReLU())
            self.trunk = nn.Sequential(nn.Linear(64 * 16 + 32, 128), nn.ReLU())
            self.acc = nn.Linear(128, 1)
            self.lane = nn.Linear(128, 3)

        def forward(self, frames: Any, scalars: Any) -> tuple[Any, Any]:
            h = torch.cat([self.conv(frames), self.sc(scalars)], dim=1)
            h = self.trunk(h)
            return self.acc(h), self.lane(h)

    return Policy()


def segment_split(starts: np.ndarray, share: float, seed: int) -> np.ndarray:
    """Validation mask: ``share`` of the segments (by their first frame), seeded."""
    segs = np.unique(starts)
    rng = np.random.default_rng(seed)
    val = set(rng.choice(segs, size=max(1, round(share * len(segs))), replace=False))
    return np.array([s in val for s in starts], dtype=bool)


def train_policy(
    data_paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    epochs: int = 8,
    seed: int = 0,
    batch: int = 128,
    lr: float = 1e-3,
    threads: int = 1,
    command: str = "",
    progress: Callable[[int, dict[str, float]], None] | None = None,
    file_name: str = "policy.onnx",
    init: str | Path | None = None,
    save_state: str | Path | None = None,
) -> dict[str, Any]:
    """Train (or, with ``init``, continue training a saved torch state: DAgger rounds) and
    export the policy; ``save_state`` keeps the torch weights for the next round."""
    torch = require_extra("torch", "train")
    torch.manual_seed(seed)  # type: ignore[attr-defined]
    torch.use_deterministic_algorithms(True)  # type: ignore[attr-defined]
    torch.set_num_threads(threads)  # type: ignore[attr-defined]
    d = load_demos(data_paths)
    k = d["history"]
    frames, scalars, acc, lane = d["frames"], d["scalars"], d["accel"], d["lane"]
    starts = d["starts"]
    val = segment_split(starts, 0.1, seed)
    tr_idx, va_idx = np.nonzero(~val)[0], np.nonzero(val)[0]
    model = _build(torch, k, scalars.shape[1])
    if init is not None:
        model.load_state_dict(torch.load(str(init), weights_only=True))  # type: ignore[attr-defined]
    opt = torch.optim.Adam(model.parameters(), lr=lr)  # type: ignore[attr-defined]
    steps = epochs * ((len(tr_idx) + batch - 1) // batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))  # type: ignore[attr-defined]
    counts = np.bincount(lane[tr_idx], minlength=3).astype(np.float64)
    # rare lane changes weigh more (inverse frequency, capped at 30x the keep class)
    w = np.minimum(counts.max() / np.maximum(counts, 1.0), 30.0)
    ce = torch.nn.CrossEntropyLoss(weight=torch.tensor(w, dtype=torch.float32))  # type: ignore[attr-defined]
    # quadratic up to 2 m/s^2 of error, and hard braking (the rare labels a mean-seeking
    # regression smooths away, and the ones that avoid crashes) weighs three times
    huber = torch.nn.SmoothL1Loss(beta=2.0, reduction="none")  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)

    def batch_tensors(ix: np.ndarray) -> tuple[Any, Any, Any, Any]:
        x = torch.from_numpy(stack_history(frames, ix, starts, k))  # type: ignore[attr-defined]
        s = torch.from_numpy(scalars[ix])  # type: ignore[attr-defined]
        ya = torch.from_numpy(acc[ix][:, None])  # type: ignore[attr-defined]
        yl = torch.from_numpy(lane[ix].astype(np.int64))  # type: ignore[attr-defined]
        return x, s, ya, yl

    history: list[dict[str, float]] = []
    for ep in range(epochs):
        model.train()
        perm = rng.permutation(tr_idx)
        total, nb = 0.0, 0
        for i in range(0, len(perm), batch):
            x, s, ya, yl = batch_tensors(perm[i : i + batch])
            pa, pl = model(x, s)
            wa = 1.0 + 2.0 * (ya < -2.0).float()
            loss = (wa * huber(pa, ya)).mean() + 0.5 * ce(pl, yl)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
            nb += 1
        m = _evaluate(torch, model, frames, scalars, acc, lane, starts, va_idx, k)
        m["train_loss"] = total / max(nb, 1)
        m["epoch"] = float(ep + 1)
        history.append(m)
        if progress:
            progress(ep, m)
    model.eval()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if save_state is not None:
        torch.save(model.state_dict(), str(save_state))  # type: ignore[attr-defined]
    path = out / file_name
    x0, s0, _, _ = batch_tensors(va_idx[:64])
    torch.onnx.export(  # type: ignore[attr-defined]
        model,
        (x0, s0),
        str(path),
        input_names=["frames", "scalars"],
        output_names=["accel", "lane_logits"],
        dynamic_axes={n: {0: "batch"} for n in ("frames", "scalars", "accel", "lane_logits")},
        opset_version=OPSET,
        dynamo=False,
    )
    export_error = check_export(torch, model, path, x0, s0)
    if export_error > 1e-4:
        raise RuntimeError(f"ONNX export differs from the torch policy by {export_error:.3g}")
    final = history[-1] if history else {}
    return {
        "file": path.name,
        "sha256": sha256_file(path),
        "opset": OPSET,
        "history_frames": k,
        "frame_hw": [int(frames.shape[1]), int(frames.shape[2])],
        "scalars": d["scalar_names"],
        "inputs": {"frames": "[N, 3 * history, H, W] float32 in [0, 1], oldest first",
                   "scalars": "[N, S] float32"},
        "outputs": {"accel": "[N, 1] m/s^2", "lane_logits": "[N, 3] (left, keep, right)"},
        "training": {
            "files": d["files"],
            "samples": len(acc),
            "segments": len(np.unique(starts)),
            "validation_segments": len(np.unique(starts[va_idx])),
            "epochs": epochs,
            "batch": batch,
            "lr": lr,
            "seed": seed,
            "initialised_from": None if init is None else {"file": Path(init).name,
                                                           "sha256": sha256_file(init)},
            "command": command,
        },
        # the loss weighted the rare lane changes up; the runtime divides the weights back out
        # of the softmax (logits - log w) to act on the data's class frequencies
        "lane_class_weights": [float(x) for x in w],
        "metrics_validation": {k2: v for k2, v in final.items() if k2 != "epoch"},
        "export_max_abs_error": export_error,
    }


def _evaluate(torch: Any, model: Any, frames: np.ndarray, scalars: np.ndarray, acc: np.ndarray,
              lane: np.ndarray, starts: np.ndarray, idx: np.ndarray, k: int) -> dict[str, float]:
    model.eval()
    pa, pl = [], []
    with torch.no_grad():
        for i in range(0, len(idx), 512):
            ix = idx[i : i + 512]
            x = torch.from_numpy(stack_history(frames, ix, starts, k))
            s = torch.from_numpy(scalars[ix])
            a, logit = model(x, s)
            pa.append(a.numpy().ravel())
            pl.append(logit.numpy().argmax(axis=1))
    p_acc = np.concatenate(pa) if pa else np.zeros(0)
    p_lane = np.concatenate(pl) if pl else np.zeros(0, dtype=np.int64)
    y, yl = acc[idx], lane[idx]
    change = yl != 1
    out = {
        "accel_mae": float(np.mean(np.abs(p_acc - y))) if len(y) else float("nan"),
        "accel_mae_baseline": float(np.mean(np.abs(y - np.mean(y)))) if len(y) else float("nan"),
        "lane_accuracy": float(np.mean(p_lane == yl)) if len(y) else float("nan"),
        "lane_change_recall": float(np.mean(p_lane[change] == yl[change])) if change.any() else
        float("nan"),
        "lane_change_false_rate": float(np.mean(p_lane[~change] != 1)) if (~change).any() else
        float("nan"),
        "validation_samples": float(len(y)),
    }
    return out


def check_export(torch: Any, model: Any, path: Path, frames: Any, scalars: Any) -> float:
    """Largest difference between the ONNX graph (onnxruntime) and the torch model."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ta, tl = model(frames, scalars)
    oa, ol = sess.run(["accel", "lane_logits"],
                      {"frames": frames.numpy(), "scalars": scalars.numpy()})
    return float(max(np.max(np.abs(ta.numpy() - oa)), np.max(np.abs(tl.numpy() - ol))))


def write_policy_entry(out_dir: str | Path, entry: dict[str, Any]) -> None:
    """Put the policy's entry into the model set's manifest (creating it if needed)."""
    write_manifest_entry(out_dir, "policy", entry)
