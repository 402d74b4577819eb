"""Ed25519 signatures of model sets (extra ``sign``: cryptography).

A model set's ``manifest.json`` lists every file with its sha256, so a signature over the
manifest's bytes covers the whole set: its models, its domains, its calibrations. The
signature lives beside it in ``manifest.json.sig``::

    {"v": 1, "alg": "ed25519", "key": "<public key, 64 hex>", "sig": "<signature, 128 hex>"}

Verification is switched on by the deployment, not by the set: when ``$RTA_TRUSTED_KEYS``
names a file of trusted public keys (one 64-hex Ed25519 key per line, ``#`` comments), every
model set found through a folder (``models_dir``, ``--models``, ``$RTA_MODELS_DIR``) must carry
a valid signature by one of them, or it does not load (:class:`ModelLoadError`: the arbiter
then fails closed to the safety controller, as for any model that cannot load). The shipped
sets are pinned by their manifests' sha256 inside the package instead. Keys and signatures
are RFC 8032 Ed25519 through the ``cryptography`` package; nothing here implements the
curve.

    rta models keygen --out release          # release.key (PEM, private), release.pub (hex)
    rta models sign my-models/ --key release.key
    RTA_TRUSTED_KEYS=trusted.txt rta models verify my-models/
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ._errors import MissingExtraError, ModelLoadError, require_extra

ENV_TRUSTED_KEYS = "RTA_TRUSTED_KEYS"
SIGNATURE = "manifest.json.sig"
MAX_SIGNATURE_BYTES = 4096
MAX_KEYS_FILE_BYTES = 1 << 20


def _crypto() -> Any:
    try:
        return require_extra("cryptography.hazmat.primitives.asymmetric.ed25519", "sign")
    except MissingExtraError as exc:
        raise ModelLoadError(f"model-set signatures need the extra 'sign' ({exc})") from exc


def _hex(text: Any, n: int, what: str) -> bytes:
    if not isinstance(text, str) or len(text) != 2 * n:
        raise ValueError(f"{what} must be {2 * n} hex digits")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"{what} must be {2 * n} hex digits") from None


def parse_trusted_keys(text: str, where: str = ENV_TRUSTED_KEYS) -> tuple[bytes, ...]:
    """Public keys from a trusted-keys file's text (one 64-hex key per line; ``#`` starts a
    comment). An empty list or a malformed line is a :class:`ModelLoadError` naming it."""
    keys = []
    for i, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        try:
            keys.append(_hex(s, 32, "a public key"))
        except ValueError as exc:
            raise ModelLoadError(f"{where}, line {i}: {exc}") from None
    if not keys:
        raise ModelLoadError(f"{where}: no trusted keys in it (one 64-hex key per line)")
    return tuple(keys)


def trusted_keys() -> tuple[bytes, ...] | None:
    """The keys ``$RTA_TRUSTED_KEYS`` names, or None when it is unset (no verification)."""
    path = os.environ.get(ENV_TRUSTED_KEYS)
    if not path:
        return None
    where = f"{ENV_TRUSTED_KEYS}={path}"
    try:
        p = Path(path)
        if p.stat().st_size > MAX_KEYS_FILE_BYTES:
            raise ModelLoadError(f"{where}: larger than {MAX_KEYS_FILE_BYTES} bytes")
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelLoadError(f"{where}: cannot read it ({exc})") from exc
    return parse_trusted_keys(text, where)


def signature_document(manifest: bytes, private_pem: bytes) -> bytes:
    """The ``manifest.json.sig`` bytes for ``manifest`` signed with a PEM Ed25519 key."""
    ed = _crypto()
    from cryptography.hazmat.primitives import serialization

    key = serialization.load_pem_private_key(private_pem, password=None)
    if not isinstance(key, ed.Ed25519PrivateKey):
        raise ValueError("not an Ed25519 private key")
    pub = key.public_key().public_bytes(serialization.Encoding.Raw,
                                        serialization.PublicFormat.Raw)
    doc = {"v": 1, "alg": "ed25519", "key": pub.hex(), "sig": key.sign(manifest).hex()}
    return (json.dumps(doc) + "\n").encode("ascii")


def verify_signature(manifest: bytes, sig_doc: bytes | None, keys: tuple[bytes, ...],
                     where: str) -> bytes:
    """Check ``sig_doc`` (the bytes of ``manifest.json.sig``, None if absent) over
    ``manifest`` against ``keys``; return the key that signed, or raise ModelLoadError."""
    if sig_doc is None:
        raise ModelLoadError(f"{where}: unsigned ({SIGNATURE} missing) and "
                             f"{ENV_TRUSTED_KEYS} requires a signature")
    if len(sig_doc) > MAX_SIGNATURE_BYTES:
        raise ModelLoadError(f"{where}/{SIGNATURE}: larger than {MAX_SIGNATURE_BYTES} bytes")
    try:
        doc = json.loads(sig_doc.decode("utf-8"))
        if not isinstance(doc, dict) or doc.get("v") != 1 or doc.get("alg") != "ed25519":
            raise ValueError('expected {"v": 1, "alg": "ed25519", "key": ..., "sig": ...}')
        key = _hex(doc.get("key"), 32, "key")
        sig = _hex(doc.get("sig"), 64, "sig")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelLoadError(f"{where}/{SIGNATURE}: malformed ({exc})") from None
    if key not in keys:
        raise ModelLoadError(f"{where}/{SIGNATURE}: signed by key {key.hex()[:16]}..., "
                             f"which is not in {ENV_TRUSTED_KEYS}")
    ed = _crypto()
    from cryptography.exceptions import InvalidSignature

    try:
        ed.Ed25519PublicKey.from_public_bytes(key).verify(sig, manifest)
    except InvalidSignature:
        raise ModelLoadError(f"{where}/{SIGNATURE}: the signature does not match the "
                             "manifest (changed after signing?)") from None
    return key


def generate_key() -> tuple[bytes, str]:
    """A new Ed25519 key: (private key as unencrypted PEM, public key as 64 hex)."""
    ed = _crypto()
    from cryptography.hazmat.primitives import serialization

    key = ed.Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    pub = key.public_key().public_bytes(serialization.Encoding.Raw,
                                        serialization.PublicFormat.Raw)
    return pem, pub.hex()


__all__ = [
    "ENV_TRUSTED_KEYS",
    "SIGNATURE",
    "generate_key",
    "parse_trusted_keys",
    "signature_document",
    "trusted_keys",
    "verify_signature",
]
