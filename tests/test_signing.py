"""Ed25519 signatures of model sets (issue 30, item 7): RFC 8032's test vector, sign and
verify, and every way a set can be refused once $RTA_TRUSTED_KEYS is set, down to the
arbiter failing closed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("cryptography")

from rta_sdk._artifacts import ModelSet
from rta_sdk._cli import main
from rta_sdk._errors import ModelLoadError
from rta_sdk._signing import (
    ENV_TRUSTED_KEYS,
    SIGNATURE,
    generate_key,
    parse_trusted_keys,
    signature_document,
    verify_signature,
)

SHIPPED = Path(__file__).resolve().parent.parent / "rta_sdk" / "models"

# RFC 8032, section 7.1, TEST 1 (the empty message)
RFC_SECRET = "9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60"
RFC_PUBLIC = "d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a"
RFC_SIG = ("e5564300c360ac729086e2cc806e828a84877f1eb8e5d974d873e06522490155"
           "5fb8821590a33bacc61e39701cf9b46bd25bf5f0595bbe24655141438e7a100b")


def test_rfc8032_test_vector_1() -> None:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(RFC_SECRET))
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    doc = json.loads(signature_document(b"", pem))
    assert doc == {"v": 1, "alg": "ed25519", "key": RFC_PUBLIC, "sig": RFC_SIG}
    keys = parse_trusted_keys(f"# release key\n{RFC_PUBLIC}  # 2026\n\n")
    assert verify_signature(b"", json.dumps(doc).encode(), keys, "set") == bytes.fromhex(
        RFC_PUBLIC)
    with pytest.raises(ModelLoadError, match="does not match"):
        verify_signature(b"x", json.dumps(doc).encode(), keys, "set")


@pytest.mark.parametrize(("text", "match"), [
    ("", "no trusted keys"), ("# only a comment\n", "no trusted keys"),
    ("abc\n", "line 1: a public key must be 64 hex"), (RFC_PUBLIC + "\nzz" * 32, "line 2"),
])
def test_a_bad_trusted_keys_file_names_its_line(text: str, match: str) -> None:
    with pytest.raises(ModelLoadError, match=match):
        parse_trusted_keys(text)


@pytest.fixture
def signed(tmp_path: Path, monkeypatch) -> tuple[Path, Path, str]:
    """A copy of the shipped CARLA set, signed with a new key that is trusted."""
    d = tmp_path / "set"
    shutil.copytree(SHIPPED, d, ignore=shutil.ignore_patterns("highway", "*.md"))
    assert main(["models", "keygen", "--out", str(tmp_path / "rel")]) == 0
    assert (tmp_path / "rel.key").stat().st_mode & 0o777 == 0o600
    pub = (tmp_path / "rel.pub").read_text().strip()
    assert main(["models", "sign", str(d), "--key", str(tmp_path / "rel.key")]) == 0
    trusted = tmp_path / "trusted.txt"
    trusted.write_text(pub + "\n")
    monkeypatch.setenv(ENV_TRUSTED_KEYS, str(trusted))
    return d, trusted, pub


def test_a_signed_set_loads_and_verifies(signed, capsys) -> None:
    d, _, pub = signed
    ms = ModelSet.locate(d)
    assert ms.signed_by == bytes.fromhex(pub)
    assert main(["models", "verify", str(d)]) == 0
    out = capsys.readouterr().out
    assert f"signed by trusted key {pub}" in out and "every sha256 matches" in out


def test_without_trusted_keys_nothing_is_required(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(ENV_TRUSTED_KEYS, raising=False)
    d = tmp_path / "set"
    shutil.copytree(SHIPPED, d, ignore=shutil.ignore_patterns("highway", "*.md"))
    assert ModelSet.locate(d).signed_by is None  # unsigned: the default deployment


def test_a_widened_domain_breaks_the_signature(signed, capsys, monkeypatch) -> None:
    """A domain widened within the schema's range (cloudiness 95 -> 100 %, which the domain
    check accepts: +/-1e308 it refuses by itself): every file's sha256 still matches, so only
    the signature can tell."""
    from rta_sdk._surrogate.onnx import OnnxSurrogate

    d, trusted, _ = signed
    man = json.loads((d / "manifest.json").read_text())
    man["surrogate"]["domain"]["max"][4] = 100.0
    (d / "manifest.json").write_text(json.dumps(man, indent=2))
    monkeypatch.delenv(ENV_TRUSTED_KEYS)
    assert OnnxSurrogate.load(d).n_controllers == 2  # without signatures it would drive
    monkeypatch.setenv(ENV_TRUSTED_KEYS, str(trusted))
    with pytest.raises(ModelLoadError, match="does not match the manifest"):
        ModelSet.locate(d)
    assert main(["models", "verify", str(d)]) == 2
    assert "does not match" in capsys.readouterr().err


def test_unsigned_wrong_key_or_garbage_is_refused(signed, tmp_path: Path) -> None:
    d, trusted, _ = signed
    raw = (d / SIGNATURE).read_bytes()
    (d / SIGNATURE).unlink()
    with pytest.raises(ModelLoadError, match="unsigned"):
        ModelSet.locate(d)
    other = generate_key()[1]
    (d / SIGNATURE).write_bytes(raw)
    trusted.write_text(other + "\n")
    with pytest.raises(ModelLoadError, match="not in RTA_TRUSTED_KEYS"):
        ModelSet.locate(d)
    trusted.write_text(json.loads(raw)["key"] + "\n")
    for junk in (b"\xff\xfe", b"[]", b'{"v": 2}', b'{"v":1,"alg":"ed25519","key":"00","sig":""}',
                 b"{" * 10_000):
        (d / SIGNATURE).write_bytes(junk)
        with pytest.raises(ModelLoadError, match=SIGNATURE):
            ModelSet.locate(d)
    trusted.unlink()
    with pytest.raises(ModelLoadError, match="cannot read it"):
        ModelSet.locate(d)


def test_a_tampered_model_file_is_caught_by_verify(signed, capsys) -> None:
    d, _, _ = signed
    f = d / "surrogate.onnx"
    raw = bytearray(f.read_bytes())
    raw[100] ^= 1
    f.write_bytes(bytes(raw))
    assert main(["models", "verify", str(d)]) == 2
    assert "sha256 mismatch" in capsys.readouterr().err


def test_the_arbiter_fails_closed_on_an_untrusted_set(signed) -> None:
    """An arbiter whose surrogate's set is not signed by a trusted key starts and keeps the
    safety controller in charge, the reason recorded, as for a model that cannot load."""
    import dataclasses

    from rta_sdk import Arbiter, Observation, load_config, nominal_av_features

    d, trusted, _ = signed
    trusted.write_text(generate_key()[1] + "\n")
    cfg = load_config()
    cfg = dataclasses.replace(cfg, surrogate=dataclasses.replace(cfg.surrogate,
                                                                 models_dir=str(d)))
    arbiter = Arbiter(cfg)
    assert arbiter.model_error is not None and "not in RTA_TRUSTED_KEYS" in arbiter.model_error
    dec = arbiter.step(Observation(0.0, 5.0, nominal_av_features(), segment=0,
                                   segment_remaining_m=100.0))
    assert dec.controller == "safety"
