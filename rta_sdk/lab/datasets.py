"""``rta data fetch|where``: the Dynamic Simplex authors' CARLA data, built on the user's machine.

The data are not shipped (the authors' repository states no license for them). ``rta data
fetch`` builds the folder `rta eval` and `rta train all` read from the authors' public
repository at the pinned commit (``rta_sdk/data/dynamic_simplex.json``: repository, commit,
each file's source path and sha256), into the user data directory where those commands find
it by default. Every file is checked against its pinned sha256 before it is written; a file
already there with the right sha256 is kept. The table of historical segments is the 8,712 of
the authors' 10,890 rows the shipped models were trained on, in the same order (the row
numbers are pinned): ``rta train all`` on the fetched folder rebuilds the shipped models.

Git does the transfer (``git fetch --depth 1`` of the one commit into a temporary bare
repository): ``--source`` takes the repository's URL (the default), or a local clone or
mirror, which is read in place (``git cat-file``: only the pinned files need be in it).

Where the data are looked for (:func:`default_dynamic_simplex_dir`): ``$RTA_DATA_DIR``, else
the user data directory (``$XDG_DATA_HOME/rta-sdk``, by default ``~/.local/share/rta-sdk``),
else ``../shared/data`` beside a development checkout.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from rta_sdk._errors import RtaError

PIN_RESOURCE = "dynamic_simplex.json"
FOLDER = "dynamic-simplex"


class DataFetchError(RtaError):
    """The data could not be fetched or did not match their pinned checksums."""


def user_data_dir() -> Path:
    """``$XDG_DATA_HOME/rta-sdk`` (by default ``~/.local/share/rta-sdk``)."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "rta-sdk"


def default_data_root() -> Path:
    """The folder that holds ``dynamic-simplex/``: ``$RTA_DATA_DIR``, else the user data
    directory if the data are there, else ``../shared/data`` if it exists (a development
    checkout), else the user data directory (where ``rta data fetch`` writes)."""
    env = os.environ.get("RTA_DATA_DIR")
    if env:
        return Path(env)
    user = user_data_dir()
    if (user / FOLDER).is_dir():
        return user
    dev = Path("../shared/data")
    if (dev / FOLDER).is_dir():
        return dev
    return user


def default_dynamic_simplex_dir() -> Path:
    return default_data_root() / FOLDER


def missing_data_hint(folder: Path) -> str:
    return (f"{folder}: the authors' data are not there; build them with `rta data fetch` "
            "(or give --data-dir, or set RTA_DATA_DIR)")


def pin() -> dict[str, Any]:
    """The pinned description of the data (repository, commit, files and checksums)."""
    text = resources.files("rta_sdk").joinpath("data", PIN_RESOURCE).read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


@dataclass(frozen=True)
class FetchReport:
    folder: Path
    written: int
    kept: int
    commit: str


def _git(args: list[str], cwd: Path | None = None) -> bytes:
    try:
        res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, check=False,
                             timeout=900)
    except FileNotFoundError:
        raise DataFetchError("git is not installed: rta data fetch needs it") from None
    except subprocess.TimeoutExpired:
        raise DataFetchError(f"git {args[0]}: no answer within 15 minutes") from None
    if res.returncode != 0:
        lines = res.stderr.decode("utf-8", "replace").strip().splitlines()
        fatal = [x for x in lines if x.startswith(("fatal:", "error:"))]
        msg = (fatal or lines or ["failed"])[0]
        raise DataFetchError(f"git {args[0]} ({' '.join(args[1:])[:120]}): {msg}")
    return bytes(res.stdout)


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _needed(folder: Path, entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for e in entries:
        p = folder / e["path"]
        if not (p.is_file() and _sha(p.read_bytes()) == e["sha256"]):
            out.append(e)
    return out


def _rows(table: bytes, rows: list[int], where: str) -> bytes:
    lines = table.decode("utf-8").splitlines()
    try:
        picked = [lines[i] for i in rows]
    except IndexError:
        raise DataFetchError(f"{where}: fewer rows than the pinned selection") from None
    return ("\n".join(picked) + "\n").encode("utf-8")


def _progress(items: list[Any], show: bool) -> Any:
    if not show:
        return items
    try:
        from tqdm import tqdm
    except ImportError:
        return items
    return tqdm(items, desc="files", unit="file")


def fetch(dest: Path | None = None, source: str | None = None,
          show_progress: bool = True) -> FetchReport:
    """Build ``dest/dynamic-simplex`` (default: :func:`user_data_dir`) from ``source`` (default:
    the pinned repository) at the pinned commit. Raises :class:`DataFetchError` naming the file
    on any checksum mismatch (nothing of that file is written)."""
    spec = pin()
    root = dest if dest is not None else user_data_dir()
    folder = root / FOLDER
    src = source or str(spec["repository"])
    commit = str(spec["commit"])
    files: list[dict[str, Any]] = list(spec["files"])
    tables: list[dict[str, Any]] = list(spec["tables"])
    todo_files = _needed(folder, files)
    todo_tables = _needed(folder, tables)
    kept = len(files) + len(tables) - len(todo_files) - len(todo_tables)
    if not todo_files and not todo_tables:
        return FetchReport(folder, 0, kept, commit)
    with tempfile.TemporaryDirectory(prefix="rta-data-") as tmp:
        if Path(src).is_dir():
            repo = Path(src)  # a local clone or mirror: read in place, nothing transferred
            if show_progress:
                print(f"rta data fetch: reading {src} at {commit[:12]}", file=sys.stderr)
        else:
            repo = Path(tmp) / "repo.git"
            _git(["init", "--quiet", "--bare", str(repo)])
            if show_progress:
                print(f"rta data fetch: {src} at {commit[:12]} ...", file=sys.stderr)
            _git(["fetch", "--quiet", "--depth", "1", src, commit], cwd=repo)
        work = [(e, "file") for e in todo_files] + [(e, "table") for e in todo_tables]
        written = 0
        for e, kind in _progress(work, show_progress):
            where = f"{src}@{commit[:12]}:{e['source']}"
            blob = _git(["cat-file", "blob", f"{commit}:{e['source']}"], cwd=repo)
            if kind == "table":
                if _sha(blob) != e["source_sha256"]:
                    raise DataFetchError(f"{where}: sha256 {_sha(blob)[:16]}... is not the "
                                         f"pinned {e['source_sha256'][:16]}...")
                blob = _rows(blob, list(e["rows"]), where)
            if _sha(blob) != e["sha256"]:
                raise DataFetchError(f"{where} -> {e['path']}: sha256 {_sha(blob)[:16]}... is "
                                     f"not the pinned {e['sha256'][:16]}...")
            _write(folder / e["path"], blob)
            written += 1
    (folder / "SOURCE.md").write_text(
        f"# The Dynamic Simplex authors' CARLA data\n\nBuilt by `rta data fetch` from "
        f"{spec['repository']} at commit {commit}; {spec['paper']}.\n\nLicense: "
        f"{spec['license']}.\n", "utf-8")
    return FetchReport(folder, written, kept, commit)


def add_parser(sub: Any) -> None:
    p = sub.add_parser("data", help="the authors' CARLA data that rta eval and rta train read")
    s = p.add_subparsers(dest="data_command", required=True)
    f = s.add_parser("fetch", help="build the data folder from the authors' public repository "
                     "at the pinned commit (checksums checked; needs git)")
    f.add_argument("--dest", default=None, help=f"folder to hold {FOLDER}/ (default: the user "
                   "data directory, where rta eval and rta train look)")
    f.add_argument("--source", default=None,
                   help="the repository's URL or a local clone or mirror (default: the pinned "
                   "GitHub repository)")
    f.set_defaults(func=_cmd_fetch)
    w = s.add_parser("where", help="print the data folder rta eval and rta train use by default")
    w.set_defaults(func=_cmd_where)


def _cmd_fetch(args: argparse.Namespace) -> int:
    dest = Path(args.dest) if args.dest else None
    rep = fetch(dest, args.source)
    print(f"{rep.folder}: {rep.written} file(s) written, {rep.kept} already there "
          f"(commit {rep.commit[:12]}, every sha256 checked)")
    if dest is not None and Path(args.dest).resolve() != user_data_dir().resolve():
        print(f"  (not the default location: give --data-dir {rep.folder} or set "
              f"RTA_DATA_DIR={Path(args.dest)})")
    return 0


def _cmd_where(args: argparse.Namespace) -> int:
    d = default_dynamic_simplex_dir()
    ok = (d / "historical_segments.csv").is_file()
    print(f"{d}{'' if ok else '  (missing: run rta data fetch)'}")
    return 0 if ok else 1
