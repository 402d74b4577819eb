"""``rta models keygen / sign / verify``: the command line of :mod:`rta_sdk._signing`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from ._artifacts import ModelSet
from ._errors import ModelLoadError
from ._signing import ENV_TRUSTED_KEYS, SIGNATURE, generate_key, signature_document


def add_parser(sub: Any) -> None:
    p = sub.add_parser("models", help="sign and verify model sets (extra: sign)")
    s = p.add_subparsers(dest="models_command", required=True)
    k = s.add_parser("keygen", help="a new Ed25519 key pair: OUT.key (private) and OUT.pub")
    k.add_argument("--out", required=True, help="path prefix of the two files")
    k.set_defaults(func=_cmd_keygen)
    g = s.add_parser("sign", help="write DIR/manifest.json.sig")
    g.add_argument("dir")
    g.add_argument("--key", required=True, help="the PEM private key (from keygen)")
    g.set_defaults(func=_cmd_sign)
    v = s.add_parser("verify", help="check every file's sha256 and, with $RTA_TRUSTED_KEYS "
                     "or --keys, the signature")
    v.add_argument("dir")
    v.add_argument("--keys", default=None, help="trusted-keys file (default: $RTA_TRUSTED_KEYS)")
    v.set_defaults(func=_cmd_verify)


def _cmd_keygen(args: argparse.Namespace) -> int:
    pem, pub = generate_key()
    key_path, pub_path = Path(f"{args.out}.key"), Path(f"{args.out}.pub")
    for path in (key_path, pub_path):
        if path.exists():
            print(f"rta models keygen: {path} exists; not overwritten", file=sys.stderr)
            return 2
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(pem)
    pub_path.write_text(pub + "\n", encoding="ascii")
    print(f"wrote {key_path} (private: keep it off the vehicle) and {pub_path}: {pub}")
    return 0


def _cmd_sign(args: argparse.Namespace) -> int:
    try:
        ms = ModelSet(Path(args.dir))
        ms.verify_files()
        doc = signature_document(ms.manifest_bytes, Path(args.key).read_bytes())
    except (ModelLoadError, OSError, ValueError) as exc:
        print(f"rta models sign: {exc}", file=sys.stderr)
        return 2
    (Path(args.dir) / SIGNATURE).write_bytes(doc)
    print(f"wrote {Path(args.dir) / SIGNATURE} (key {json.loads(doc)['key']})")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    try:
        if args.keys:
            os.environ[ENV_TRUSTED_KEYS] = args.keys
        ms = ModelSet.locate(args.dir)
        n = ms.verify_files()
    except ModelLoadError as exc:
        print(f"rta models verify: {exc}", file=sys.stderr)
        return 2
    signed = ms.signed_by
    print(f"{args.dir}: {n} file(s), every sha256 matches"
          + (f"; signed by trusted key {signed.hex()}" if signed else
             f"; signature not checked ({ENV_TRUSTED_KEYS} unset)"))
    return 0
