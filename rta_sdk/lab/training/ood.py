"""Training and calibrating the OOD detector's VAE on nominal frames (extra ``train``: torch).

Frames of a drive are split by scene: the folder's frames, in name order, are cut into
contiguous stretches, each with a role (``T`` trains the VAE, ``C`` calibrates, ``H`` is held
out for the report), and ``guard`` frames are dropped where two roles meet (neighbouring
frames are near-duplicates: a calibration frame next to a training frame is not a new scene).
A separate calibration folder (``calib_dir``) replaces the split: every frame of ``frames_dir``
trains, the calibration folder's first stretches calibrate and its last is held out.

Stages: :func:`load_frames`, :func:`fit_vae` (augmented batches), :func:`export_onnx`,
:func:`score_frames` (the ONNX graph itself, seeded noise), :func:`calibrate` (optionally with
augmented copies of the calibration frames), then the manifest entry and the calibration
report (:mod:`rta_sdk.lab.training.ood_report`).
Seeded, deterministic algorithms, one thread: the same frames and seed give the same
weights on the same machine.
The ONNX graph takes ``image`` [1, 3, h, w] and ``noise`` [S, latent] and returns ``scores``
[S], the mean squared reconstruction error of each of the S decoded samples, and
``coarse_scores`` [S], the same error between 8 x 8 block means of frame and reconstruction.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rta_sdk._artifacts import sha256_file, write_manifest_entry
from rta_sdk._errors import require_extra
from rta_sdk._monitors.image import load_image
from rta_sdk._monitors.ood import SCORE_KINDS, frame_complexity, preprocess, relative_scores

INPUT_HW = (72, 128)
LATENT = 32
# the coarse score compares 8 x 8 block means of frame and reconstruction (see monitors.ood)
COARSE_BLOCK = 8
# the shipped recipe, chosen by benchmarks/eval_ood_scenes.py (docs/monitors.md): stretches of
# 5 frames of the 100; calibration blocks between training blocks (as the paper's recipe; on
# unseen stretches it detected shifts best), a gap, then the held-out stretch for the report
DEFAULT_ROLES = "TTTTCCT-HHH-TTTTCCTT"
DEFAULT_GUARD = 0

Augment = Literal["none", "nominal", "strong"]


def _build(torch: Any, hw: tuple[int, int] = INPUT_HW) -> Any:
    nn = torch.nn

    class VAE(nn.Module):  # type: ignore[misc, name-defined]
        def __init__(self) -> None:
            super().__init__()
            self.enc = nn.Sequential(
                nn.Conv2d(3, 16, 4, 2, 1),
                nn.ReLU(),
                nn.Conv2d(16, 32, 4, 2, 1),
                nn.ReLU(),
                nn.Conv2d(32, 64, 4, 2, 1),
                nn.ReLU(),
                nn.Flatten(),
            )
            flat = 64 * (hw[0] // 8) * (hw[1] // 8)
            self.mu = nn.Linear(flat, LATENT)
            self.logvar = nn.Linear(flat, LATENT)
            self.dec_fc = nn.Linear(LATENT, flat)
            self.dec = nn.Sequential(
                nn.ConvTranspose2d(64, 32, 4, 2, 1),
                nn.ReLU(),
                nn.ConvTranspose2d(32, 16, 4, 2, 1),
                nn.ReLU(),
                nn.ConvTranspose2d(16, 3, 4, 2, 1),
                nn.Sigmoid(),
            )

        def encode(self, x: Any) -> tuple[Any, Any]:
            h = self.enc(x)
            return self.mu(h), self.logvar(h)

        def decode(self, z: Any) -> Any:
            h = self.dec_fc(z).view(-1, 64, hw[0] // 8, hw[1] // 8)
            return self.dec(h)

        def forward(self, x: Any, noise: Any) -> Any:
            mu, logvar = self.encode(x)
            z = mu + noise * torch.exp(0.5 * logvar)
            rec = self.decode(z)
            fine = ((rec - x) ** 2).mean(dim=(1, 2, 3))
            pool = torch.nn.functional.avg_pool2d
            coarse = ((pool(rec, COARSE_BLOCK) - pool(x, COARSE_BLOCK)) ** 2).mean(dim=(1, 2, 3))
            return fine, coarse

    return VAE()


def split_indices(n: int, block: int = 10) -> dict[str, list[int]]:
    """The old block split (blocks 2, 7 calibrate; 4, 9 held out), kept to reproduce the
    figures of models trained with it; it leaks scenes (see docs/monitors.md)."""
    if n < 10 * block:
        raise ValueError(f"need at least {10 * block} frames, got {n}")
    out: dict[str, list[int]] = {"train": [], "calibration": [], "held_out": []}
    for i in range(n):
        b = (i // block) % 10
        key = "calibration" if b in (2, 7) else "held_out" if b in (4, 9) else "train"
        out[key].append(i)
    return out


_ROLE = {"T": "train", "C": "calibration", "H": "held_out", "-": "unused"}


def scene_split(
    n: int, roles: str = DEFAULT_ROLES, guard: int = DEFAULT_GUARD
) -> dict[str, list[int]]:
    """Contiguous stretches, one per letter of ``roles`` (T train, C calibrate, H held out,
    ``-`` unused), of nearly equal length; ``guard`` frames are dropped on each side of a
    boundary between different roles. Every role in ``roles`` must keep at least one frame."""
    if not roles or set(roles) - set(_ROLE):
        raise ValueError(
            f"roles {roles!r}: use the letters T (train), C (calibrate), H (hold out), - (unused)"
        )
    if "T" not in roles or "C" not in roles:
        raise ValueError(f"roles {roles!r}: need at least one T and one C stretch")
    if guard < 0:
        raise ValueError(f"guard = {guard}: must be >= 0")
    k = len(roles)
    edges = [round(i * n / k) for i in range(k + 1)]
    out: dict[str, list[int]] = {"train": [], "calibration": [], "held_out": [], "unused": []}
    for j, r in enumerate(roles):
        lo, hi = edges[j], edges[j + 1]
        if j > 0 and roles[j - 1] != r:
            lo += guard
        if j < k - 1 and roles[j + 1] != r:
            hi -= guard
        out[_ROLE[r]].extend(range(lo, max(lo, hi)))
    for r in set(roles):
        if not out[_ROLE[r]]:
            raise ValueError(
                f"{n} frames are too few for roles {roles!r} with guard {guard}: "
                f"no {_ROLE[r]} frame left"
            )
    del out["unused"]
    return out


def frames_in(folder: str | Path) -> list[Path]:
    if not Path(folder).is_dir():
        raise FileNotFoundError(f"{folder}: not a folder")
    files = sorted(Path(p) for p in glob.glob(str(Path(folder) / "*.png")))
    if not files:
        raise FileNotFoundError(f"{folder}: no .png frames")
    return files


def load_frames(files: Sequence[Path], hw: tuple[int, int]) -> np.ndarray:
    """N x 3 x h x w float32, each frame block-averaged to the model's input."""
    out = []
    for f in files:
        try:
            out.append(preprocess(load_image(str(f)), hw))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{f}: {exc}") from exc
    return np.concatenate(out)


def augment_batch(torch: Any, xb: Any, gen: Any, kind: Augment) -> Any:
    """Nominal variation, not faults.

    ``nominal``: a horizontal flip, shifts of up to 4 px, brightness x [0.9, 1.1] (the
    original recipe). ``strong``: also a zoom-in crop (x1-1.15), rotation +-3 degrees, shear
    +-0.05 (a cheap stand-in for perspective), translation +-6 %, contrast and saturation
    x [0.8, 1.2], brightness x [0.8, 1.2], per-channel gain x [0.95, 1.05] (white balance;
    never a channel swap, which is a fault the detector must see).
    """
    if kind == "none":
        return xb
    if float(torch.rand(1, generator=gen)) < 0.5:
        xb = torch.flip(xb, dims=(3,))
    n = xb.shape[0]
    if kind == "nominal":
        dy, dx = (int(v) for v in torch.randint(-4, 5, (2,), generator=gen))
        xb = torch.roll(xb, shifts=(dy, dx), dims=(2, 3))
        gain = 0.9 + 0.2 * torch.rand(n, 1, 1, 1, generator=gen)
        return torch.clamp(xb * gain, 0.0, 1.0)

    def u(lo: float, hi: float, *shape: int) -> Any:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen)

    scale = 1.0 / u(1.0, 1.15, n)
    rot = u(-3.0, 3.0, n) * (np.pi / 180.0)
    shear = u(-0.05, 0.05, n)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0] = scale * torch.cos(rot)
    theta[:, 0, 1] = -scale * torch.sin(rot) + shear
    theta[:, 1, 0] = scale * torch.sin(rot)
    theta[:, 1, 1] = scale * torch.cos(rot)
    theta[:, :, 2] = u(-0.06, 0.06, n, 2)
    F = torch.nn.functional
    grid = F.affine_grid(theta, list(xb.shape), align_corners=False)
    xb = F.grid_sample(xb, grid, padding_mode="border", align_corners=False)
    grey = xb.mean(dim=1, keepdim=True)
    xb = grey + u(0.8, 1.2, n, 1, 1, 1) * (xb - grey)  # saturation
    mean = xb.mean(dim=(1, 2, 3), keepdim=True)
    xb = mean + u(0.8, 1.2, n, 1, 1, 1) * (xb - mean)  # contrast
    xb = xb * u(0.8, 1.2, n, 1, 1, 1) * u(0.95, 1.05, n, 3, 1, 1)
    return torch.clamp(xb, 0.0, 1.0)


def fit_vae(
    X: np.ndarray,
    *,
    epochs: int,
    seed: int,
    augment: Augment = "nominal",
    progress: Callable[[int, float], None] | None = None,
) -> Any:
    """Train the VAE on N x 3 x h x w frames (ELBO: summed squared error + KL), batches of 16."""
    torch = require_extra("torch", "train")
    torch.manual_seed(seed)  # type: ignore[attr-defined]
    torch.use_deterministic_algorithms(True)  # type: ignore[attr-defined]
    torch.set_num_threads(1)  # type: ignore[attr-defined]
    xt = torch.tensor(X)  # type: ignore[attr-defined]
    n_train = len(X)
    model = _build(torch, (X.shape[2], X.shape[3]))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)  # type: ignore[attr-defined]
    gen = torch.Generator().manual_seed(seed)  # type: ignore[attr-defined]
    for ep in range(epochs):
        perm = torch.randperm(n_train, generator=gen)  # type: ignore[attr-defined]
        total = 0.0
        for i in range(0, n_train, 16):
            with torch.no_grad():  # type: ignore[attr-defined]
                xb = augment_batch(torch, xt[perm[i : i + 16]], gen, augment)
            mu, logvar = model.encode(xb)
            z = mu + torch.randn(mu.shape, generator=gen) * torch.exp(0.5 * logvar)  # type: ignore[attr-defined]
            rec = model.decode(z)
            rec_loss = ((rec - xb) ** 2).sum(dim=(1, 2, 3)).mean()
            kl = -0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(dim=1).mean()
            loss = rec_loss + kl
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach())
        if progress:
            progress(ep, total)
    model.eval()
    return model


def export_onnx(model: Any, path: Path, hw: tuple[int, int], n_samples: int = 10) -> Any:
    """Write the graph and return a single-thread onnxruntime session on it."""
    torch = require_extra("torch", "train")
    from rta_sdk._artifacts import single_thread_session

    dummy = (torch.zeros(1, 3, *hw), torch.zeros(n_samples, LATENT))  # type: ignore[attr-defined]
    torch.onnx.export(  # type: ignore[attr-defined]
        model,
        dummy,
        str(path),
        input_names=["image", "noise"],
        output_names=["scores", "coarse_scores"],
        dynamic_axes={
            "noise": {0: "samples"},
            "scores": {0: "samples"},
            "coarse_scores": {0: "samples"},
        },
        opset_version=17,
        dynamo=False,
    )
    return single_thread_session(path, str(path))


@dataclass(frozen=True, slots=True)
class FrameScores:
    """Raw reconstruction errors (N x S), their coarse counterparts (N x S) and each frame's
    fine-detail energy (N)."""

    mse: np.ndarray
    coarse: np.ndarray
    complexity: np.ndarray

    def of_kind(self, kind: str) -> np.ndarray:
        if kind == "coarse":
            return self.coarse
        if kind == "relative":
            return np.stack(
                [relative_scores(m, c) for m, c in zip(self.mse, self.complexity, strict=True)]
            )
        return self.mse


def score_frames(
    sess: Any, X: np.ndarray, rng: np.random.Generator, n_samples: int = 10
) -> FrameScores:
    """The scores the monitor computes, frame by frame, with noise drawn from ``rng``."""
    mse, coarse, cx = [], [], []
    for x in X:
        eps = rng.standard_normal((n_samples, LATENT)).astype(np.float32)
        s, c = sess.run(["scores", "coarse_scores"], {"image": x[None], "noise": eps})
        mse.append(np.asarray(s, dtype=np.float64).ravel())
        coarse.append(np.asarray(c, dtype=np.float64).ravel())
        cx.append(frame_complexity(x[None]))
    return FrameScores(np.stack(mse), np.stack(coarse), np.asarray(cx))


def augmented_copies(X: np.ndarray, copies: int, seed: int) -> np.ndarray:
    """``copies`` strongly augmented variants of each frame (for calibration)."""
    if copies <= 0:
        return X[:0]
    torch = require_extra("torch", "train")
    gen = torch.Generator().manual_seed(seed)  # type: ignore[attr-defined]
    xt = torch.tensor(X)  # type: ignore[attr-defined]
    with torch.no_grad():  # type: ignore[attr-defined]
        out = [augment_batch(torch, xt, gen, "strong").numpy() for _ in range(copies)]
    return np.concatenate(out).astype(np.float32)


@dataclass(frozen=True, slots=True)
class OodRecipe:
    """How a model set is trained and calibrated (the defaults: the shipped recipe)."""

    epochs: int = 300
    seed: int = 0
    n_samples: int = 10
    input_hw: tuple[int, int] = INPUT_HW
    roles: str = DEFAULT_ROLES
    guard: int = DEFAULT_GUARD
    augment: Augment = "nominal"
    calib_copies: int = 0  # augmented copies per calibration frame
    score: str = "relative"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        h, w = self.input_hw
        if h < 8 or w < 8 or h % 8 or w % 8:
            raise ValueError(f"input_hw {self.input_hw}: both sides must be multiples of 8")
        if self.score not in SCORE_KINDS:
            raise ValueError(f"score {self.score!r}: use one of {', '.join(SCORE_KINDS)}")
        scene_split(len(self.roles) * (2 * self.guard + 1), self.roles, self.guard)  # roles valid
        if self.epochs < 1 or self.n_samples < 1 or self.calib_copies < 0:
            raise ValueError("epochs and n_samples must be >= 1, calib_copies >= 0")


@dataclass(frozen=True, slots=True)
class OodTraining:
    """What :func:`train_ood` produced: the manifest entry and the scores the report needs."""

    entry: dict[str, Any]
    out_dir: Path
    train: FrameScores
    calibration: np.ndarray  # the calibration scores written (of the recipe's kind)
    held_out: FrameScores | None
    held_out_frames: list[str]


def train_ood(
    frames_dir: str | Path,
    out_dir: str | Path,
    *,
    calib_dir: str | Path | None = None,
    recipe: OodRecipe | None = None,
    progress: Callable[[int, float], None] | None = None,
    command: str = "",
    **overrides: Any,
) -> OodTraining:
    """Train, export, calibrate and write ``ood_vae.onnx``, ``ood_calibration.json`` and the
    ``ood`` entry of ``manifest.json`` in ``out_dir`` (other entries of an existing manifest
    are kept). ``overrides`` are :class:`OodRecipe` fields (``epochs=2``)."""
    rc = recipe or OodRecipe()
    if overrides:
        from dataclasses import replace

        rc = replace(rc, **overrides)
    hw = rc.input_hw
    files = frames_in(frames_dir)
    if calib_dir is None:
        split = scene_split(len(files), rc.roles, rc.guard)
        train_files = [files[i] for i in split["train"]]
        cal_files = [files[i] for i in split["calibration"]]
        held_files = [files[i] for i in split["held_out"]]
    else:
        cfiles = frames_in(calib_dir)
        train_files = files
        # the first three quarters calibrate, the last (after the guard) is held out
        k = max(1, round(len(cfiles) * 0.75)) if len(cfiles) >= 2 else len(cfiles)
        cal_files = cfiles[:k]
        held_files = cfiles[k + min(rc.guard, max(0, len(cfiles) - k - 1)) :]
    X_train = load_frames(train_files, hw)
    X_cal = load_frames(cal_files, hw)
    model = fit_vae(X_train, epochs=rc.epochs, seed=rc.seed, augment=rc.augment, progress=progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    onnx_path = out / "ood_vae.onnx"
    sess = export_onnx(model, onnx_path, hw, rc.n_samples)
    rng = np.random.default_rng(rc.seed + 1)
    X_cal_all = np.concatenate([X_cal, augmented_copies(X_cal, rc.calib_copies, rc.seed + 2)])
    cal = score_frames(sess, X_cal_all, rng, rc.n_samples).of_kind(rc.score).ravel()
    cal_path = out / "ood_calibration.json"
    cal_doc = {
        "scores": [float(v) for v in cal],
        "score": rc.score,
        "frames": [f.name for f in cal_files],
        "augmented_copies": rc.calib_copies,
        "n_samples": rc.n_samples,
    }
    cal_path.write_text(json.dumps(cal_doc) + "\n", encoding="utf-8")
    split_names = {
        "train": [f.name for f in train_files],
        "calibration": [f.name for f in cal_files],
        "held_out": [f.name for f in held_files],
    }
    entry: dict[str, Any] = {
        "file": onnx_path.name,
        "sha256": sha256_file(onnx_path),
        "input_hw": list(hw),
        "latent": LATENT,
        "calibration": {"file": cal_path.name, "sha256": sha256_file(cal_path)},
        "split": split_names,
        "training_frames": str(Path(frames_dir).name),
        "calibration_frames": str(Path(calib_dir).name) if calib_dir else None,
        "recipe": {
            "roles": rc.roles if calib_dir is None else None,
            "guard": rc.guard,
            "augment": rc.augment,
            "calib_copies": rc.calib_copies,
            "score": rc.score,
        },
        "epochs": rc.epochs,
        "seed": rc.seed,
    }
    if command:
        entry["command"] = command
    write_manifest_entry(out, "ood", entry)
    rng_t = np.random.default_rng(rc.seed + 3)
    train_scores = score_frames(sess, X_train, rng_t, rc.n_samples)
    held = (
        score_frames(
            sess, load_frames(held_files, hw), np.random.default_rng(rc.seed + 4), rc.n_samples
        )
        if held_files
        else None
    )
    return OodTraining(entry, out, train_scores, cal, held, [f.name for f in held_files])
