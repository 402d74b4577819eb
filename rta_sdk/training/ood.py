"""Training the OOD detector's VAE on nominal frames (extra ``train``: torch).

Frames are split in blocks of ten consecutive frames (neighbouring frames of a drive are
near-duplicates, so a frame-wise split would leak): blocks 2 and 7 calibrate, blocks 4 and 9
are held out for evaluation, the other six train the VAE. Training augments each batch with
horizontal flips, small shifts and brightness jitter (nominal variation, not faults).
Seeded, deterministic algorithms, one thread: the same frames and seed give the same
weights on the same machine.
The ONNX graph takes ``image`` [1, 3, h, w] and ``noise`` [S, latent] and returns ``scores``
[S]: the mean squared reconstruction error of each of the S decoded samples.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import sha256_file
from ..errors import require
from ..monitors.image import load_image
from ..monitors.ood import preprocess

INPUT_HW = (72, 128)
LATENT = 32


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
            return ((rec - x) ** 2).mean(dim=(1, 2, 3))

    return VAE()


def split_indices(n: int, block: int = 10) -> dict[str, list[int]]:
    """Block split: calibration blocks 2, 7; held-out blocks 4, 9; the rest trains."""
    if n < 10 * block:
        raise ValueError(f"need at least {10 * block} frames, got {n}")
    out: dict[str, list[int]] = {"train": [], "calibration": [], "held_out": []}
    for i in range(n):
        b = (i // block) % 10
        key = "calibration" if b in (2, 7) else "held_out" if b in (4, 9) else "train"
        out[key].append(i)
    return out


def _augment(torch: Any, xb: Any, gen: Any) -> Any:
    """Nominal variation: horizontal flip, shifts of up to 4 px, brightness x [0.9, 1.1]."""
    if float(torch.rand(1, generator=gen)) < 0.5:
        xb = torch.flip(xb, dims=(3,))
    dy, dx = (int(v) for v in torch.randint(-4, 5, (2,), generator=gen))
    xb = torch.roll(xb, shifts=(dy, dx), dims=(2, 3))
    gain = 0.9 + 0.2 * torch.rand(xb.shape[0], 1, 1, 1, generator=gen)
    return torch.clamp(xb * gain, 0.0, 1.0)


def frames_in(folder: str | Path) -> list[Path]:
    files = sorted(Path(p) for p in glob.glob(str(Path(folder) / "*.png")))
    if not files:
        raise FileNotFoundError(f"{folder}: no .png frames")
    return files


def train_ood(
    frames_dir: str | Path,
    out_dir: str | Path,
    *,
    epochs: int = 300,
    seed: int = 0,
    n_samples: int = 10,
    progress: Callable[[int, float], None] | None = None,
    input_hw: tuple[int, int] = INPUT_HW,
) -> dict[str, Any]:
    """Train the VAE on the frames of a folder (``input_hw``: the model's input size, a
    multiple of 8 each; frames are block-averaged down to it)."""
    if input_hw[0] % 8 or input_hw[1] % 8:
        raise ValueError(f"input_hw {input_hw}: both sides must be multiples of 8")
    torch = require("torch", "train")
    torch.manual_seed(seed)  # type: ignore[attr-defined]
    torch.use_deterministic_algorithms(True)  # type: ignore[attr-defined]
    torch.set_num_threads(1)  # type: ignore[attr-defined]
    files = frames_in(frames_dir)
    split = split_indices(len(files))
    X = np.concatenate([preprocess(load_image(str(f)), input_hw) for f in files])
    xt = torch.tensor(X[split["train"]])  # type: ignore[attr-defined]
    n_train = len(split["train"])
    model = _build(torch, input_hw)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)  # type: ignore[attr-defined]
    gen = torch.Generator().manual_seed(seed)  # type: ignore[attr-defined]
    for ep in range(epochs):
        perm = torch.randperm(n_train, generator=gen)  # type: ignore[attr-defined]
        total = 0.0
        for i in range(0, n_train, 16):
            xb = _augment(torch, xt[perm[i : i + 16]], gen)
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
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    onnx_path = out / "ood_vae.onnx"
    dummy = (xt[:1], torch.zeros(n_samples, LATENT))  # type: ignore[attr-defined]
    torch.onnx.export(  # type: ignore[attr-defined]
        model,
        dummy,
        str(onnx_path),
        input_names=["image", "noise"],
        output_names=["scores"],
        dynamic_axes={"noise": {0: "samples"}, "scores": {0: "samples"}},
        opset_version=17,
        dynamo=False,
    )
    # calibration scores with the ONNX graph itself, seeded noise
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed + 1)
    cal: list[float] = []
    for x in X[split["calibration"]]:
        eps = rng.standard_normal((n_samples, LATENT)).astype(np.float32)
        cal.extend(float(v) for v in sess.run(["scores"], {"image": x[None], "noise": eps})[0])
    cal_path = out / "ood_calibration.json"
    cal_doc = {
        "scores": cal,
        "frames": [files[i].name for i in split["calibration"]],
        "n_samples": n_samples,
    }
    cal_path.write_text(json.dumps(cal_doc) + "\n", encoding="utf-8")
    entry = {
        "file": onnx_path.name,
        "sha256": sha256_file(onnx_path),
        "input_hw": list(input_hw),
        "latent": LATENT,
        "calibration": {"file": cal_path.name, "sha256": sha256_file(cal_path)},
        "split": {k: [files[i].name for i in v] for k, v in split.items()},
        "training_frames": str(Path(frames_dir).name),
        "epochs": epochs,
        "seed": seed,
    }
    mpath = out / "manifest.json"
    manifest = (
        json.loads(mpath.read_text())
        if mpath.exists()
        else {"format": "rta-sdk-models", "version": 1}
    )
    manifest["ood"] = entry
    mpath.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return entry
