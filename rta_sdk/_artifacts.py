"""Model files: where a model set lives, its manifest, sha256 checks and ONNX sessions.

Every loader of a model file (the surrogate, the OOD detector, the generative models, learned
policies) goes through this module, which sits below all of them.

A *model set* is a folder holding ``manifest.json`` (``"format": "rta-sdk-models"``) and the
files it lists, each with its sha256. It is found, in order:

1. an explicit folder (``surrogate.models_dir`` in the config, ``--models`` on the command line);
2. the folder named by the ``RTA_MODELS_DIR`` environment variable;
3. the models shipped inside the package, ``rta_sdk/models/`` (``rta_sdk/models/<set>/`` for a
   named set), found with :mod:`importlib.resources`.

Files are read as bytes through the resource API, never by a path computed from
``sys.prefix`` or ``__file__``, so the shipped models load the same way from a regular or
``--user`` install, ``pip install --target``, an editable install and a zip import.
With ``$RTA_TRUSTED_KEYS`` set, a set found through a folder (1 or 2) must also carry a valid
Ed25519 signature of its manifest by one of the trusted keys (:mod:`rta_sdk._signing`).
A file name in a manifest must stay inside its set: absolute names, ``..`` and names that
resolve (through symbolic links) outside the folder are refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Mapping
from importlib import resources
from pathlib import Path, PurePosixPath
from typing import Any

from ._errors import ModelLoadError
from ._schema import Feature, FeatureKind, FeatureSchema

if sys.version_info >= (3, 11):
    from importlib.resources.abc import Traversable
else:  # pragma: no cover
    from importlib.abc import Traversable

MANIFEST = "manifest.json"
FORMAT = "rta-sdk-models"
ENV_MODELS_DIR = "RTA_MODELS_DIR"
# manifest tables naming files that are not part of the set (the training data's digest)
EXTERNAL_ENTRIES = ("training_data",)
# the sha256 of each shipped model set's manifest (the manifest lists every file's sha256, so
# this pins the whole set): a manifest edited in an installed package, a domain widened or a
# file swapped with its new digest, is refused (tests/test_model_integrity.py checks the pins)
SHIPPED_MANIFEST_SHA256 = {
    "": "e0a3609fd2d8ad9eac04fe2fa46abdaa1a08bc204947814b2951bef1957693bb",
    "highway": "e1d0310c657336384c5b0123b99499658c2e98abb52a9c57ea26f1615ba916f3",
}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest_entry(out_dir: str | Path, key: str, entry: dict[str, Any]) -> Path:
    """Put ``entry`` under ``key`` in ``out_dir``'s manifest, keeping its other entries (a new
    manifest if there is none). Written to a temporary file and renamed, so a training run that
    is stopped never leaves half a manifest."""
    mpath = Path(out_dir) / MANIFEST
    manifest: dict[str, Any] = (
        json.loads(mpath.read_text(encoding="utf-8"))
        if mpath.exists()
        else {"format": FORMAT, "version": 1}
    )
    manifest[key] = entry
    tmp = mpath.with_name(mpath.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, mpath)
    return mpath


def shipped_models(model_set: str = "") -> Traversable:
    """The package resource folder of a shipped model set ("" is the default set)."""
    root = resources.files("rta_sdk").joinpath("models")
    for part in PurePosixPath(model_set).parts if model_set else ():
        root = root.joinpath(part)
    return root


def single_thread_session(model: bytes | str | Path, label: str = "") -> Any:
    """An onnxruntime session with one intra-op and one inter-op thread, CPU provider.

    ``model`` is the serialised graph (bytes) or a file path.
    """
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    src = model if isinstance(model, bytes) else str(model)
    try:
        return ort.InferenceSession(src, so, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelLoadError(f"{label or model!s}: onnxruntime cannot load it ({exc})") from exc


class ModelSet:
    """A verified view of one model set: its manifest and its files, read as bytes."""

    __slots__ = ("_root", "label", "manifest", "manifest_bytes", "manifest_sha256", "signed_by")

    def __init__(self, root: Traversable | Path, label: str | None = None) -> None:
        self._root = root
        self.label = label if label is not None else str(root)
        mpath = root.joinpath(MANIFEST)
        where = f"{self.label}/{MANIFEST}"
        try:
            if not mpath.is_file():
                raise ModelLoadError(f"{where}: model manifest not found")
            raw = mpath.read_bytes()
            self.manifest_bytes = raw
            self.manifest_sha256 = sha256_bytes(raw)
            self.signed_by: bytes | None = None  # the trusted key that signed it, if checked
            manifest = json.loads(raw.decode("utf-8"))
        except ModelLoadError:
            raise
        except (OSError, ValueError) as exc:
            raise ModelLoadError(f"{where}: unreadable manifest ({exc})") from exc
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise ModelLoadError(f"{where}: not an rta-sdk model manifest")
        self.manifest: dict[str, Any] = manifest

    @classmethod
    def locate(cls, models_dir: str | Path | None = None, model_set: str = "") -> ModelSet:
        """The set in ``models_dir``, else ``$RTA_MODELS_DIR``, else the shipped set."""
        folder = models_dir or os.environ.get(ENV_MODELS_DIR)
        if folder:
            ms = cls(Path(folder))
            ms.check_signature()
            return ms
        label = "rta_sdk/models" + (f"/{model_set}" if model_set else "")
        ms = cls(shipped_models(model_set), label=f"<package {label}>")
        pinned = SHIPPED_MANIFEST_SHA256.get(model_set)
        if pinned is not None and ms.manifest_sha256 != pinned:
            raise ModelLoadError(
                f"{ms.label}/{MANIFEST}: sha256 {ms.manifest_sha256[:16]}... is not the "
                f"shipped manifest's ({pinned[:16]}...): the installed package was changed; "
                "reinstall rta-sdk, or give your own set with models_dir / $RTA_MODELS_DIR"
            )
        return ms

    def check_signature(self) -> None:
        """With ``$RTA_TRUSTED_KEYS`` set, require ``manifest.json.sig`` by one of its keys
        (:mod:`rta_sdk._signing`), else ModelLoadError; without it, nothing is checked."""
        from ._signing import SIGNATURE, trusted_keys, verify_signature

        keys = trusted_keys()
        if keys is None:
            return
        sig = self._root.joinpath(SIGNATURE)
        try:
            doc = sig.read_bytes() if sig.is_file() else None
        except OSError as exc:
            raise ModelLoadError(f"{self.label}/{SIGNATURE}: unreadable ({exc})") from exc
        self.signed_by = verify_signature(self.manifest_bytes, doc, keys, self.label)

    def verify_files(self) -> int:
        """Read every file the manifest lists (any table with ``file`` and ``sha256``, except
        the external :data:`EXTERNAL_ENTRIES`) and check its sha256; return how many."""
        n = 0
        stack: list[Any] = [v for k, v in self.manifest.items() if k not in EXTERNAL_ENTRIES]
        while stack:
            v = stack.pop()
            if isinstance(v, Mapping):
                if isinstance(v.get("file"), str) and "sha256" in v:
                    self.read_entry(v)
                    n += 1
                stack.extend(v.values())
            elif isinstance(v, list):
                stack.extend(v)
        return n

    def entry(self, key: str) -> Mapping[str, Any]:
        """The manifest's entry ``key`` (a table), or ModelLoadError."""
        spec = self.manifest.get(key)
        if not isinstance(spec, Mapping):
            raise ModelLoadError(f"{self.label}/{MANIFEST}: no {key!r} entry")
        return spec

    def feature_schema(self, key: str = "surrogate") -> FeatureSchema:
        """The feature schema entry ``key``'s models were trained on (its ``schema`` rows:
        name, kind, low, high, unit, integer), or ModelLoadError."""
        rows = self.entry(key).get("schema")
        where = f"{self.label}/{MANIFEST}: {key}.schema"
        if not isinstance(rows, list) or not rows:
            raise ModelLoadError(f"{where}: missing or empty")
        try:
            return FeatureSchema(
                Feature(str(r["name"]), FeatureKind(r["kind"]), float(r["low"]),
                        float(r["high"]), str(r.get("unit", "")), bool(r.get("integer", False)))
                for r in rows
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelLoadError(f"{where}: malformed ({exc})") from exc

    def _resolve(self, name: object) -> Traversable | Path:
        where = f"{self.label}/{MANIFEST}"
        if not isinstance(name, str) or not name:
            raise ModelLoadError(f"{where}: a file entry must be a non-empty name, got {name!r}")
        p = PurePosixPath(name)
        if p.is_absolute() or "\\" in name or any(part in ("..", "") for part in p.parts):
            raise ModelLoadError(f"{where}: file {name!r} points outside the model set")
        target: Traversable | Path = self._root
        for part in p.parts:
            target = target.joinpath(part)
        if isinstance(self._root, Path) and isinstance(target, Path):
            root = self._root.resolve()
            if not target.resolve().is_relative_to(root):
                raise ModelLoadError(f"{where}: file {name!r} resolves outside the model set")
        return target

    def read(self, name: object, sha256: object) -> bytes:
        """The bytes of file ``name``, checked against the manifest's ``sha256``."""
        target = self._resolve(name)
        where = f"{self.label}/{name}"
        try:
            if not target.is_file():
                raise ModelLoadError(f"{where}: model file missing")
            data = target.read_bytes()
        except ModelLoadError:
            raise
        except OSError as exc:
            raise ModelLoadError(f"{where}: unreadable ({exc})") from exc
        got = sha256_bytes(data)
        if not isinstance(sha256, str) or got != sha256:
            shown = sha256[:16] if isinstance(sha256, str) else repr(sha256)
            raise ModelLoadError(
                f"{where}: sha256 mismatch (manifest {shown}..., file {got[:16]}...): "
                "the file was modified or replaced"
            )
        return data

    def read_entry(self, spec: Mapping[str, Any]) -> bytes:
        """The verified bytes of the file a manifest entry names (``file``, ``sha256``)."""
        return self.read(spec.get("file"), spec.get("sha256"))

    def session(self, spec: Mapping[str, Any]) -> Any:
        """A single-threaded onnxruntime session on the verified file of ``spec``."""
        return single_thread_session(self.read_entry(spec), f"{self.label}/{spec.get('file')}")

    def where(self, name: str) -> str:
        return f"{self.label}/{name}"


__all__ = [
    "ENV_MODELS_DIR",
    "FORMAT",
    "MANIFEST",
    "ModelSet",
    "sha256_bytes",
    "sha256_file",
    "shipped_models",
    "single_thread_session",
]
