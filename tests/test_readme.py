"""The README's embedding example runs as written: its `rta config default > rta.toml` and
its Python block, in a fresh folder, with the shipped models."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

from rta_sdk._cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_readme_embedding_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert "rta config default > rta.toml" in "".join(blocks("bash"))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["config", "default"]) == 0
    (tmp_path / "rta.toml").write_text(out.getvalue())
    (code,) = [b for b in blocks("python") if "Arbiter(" in b]
    printed = io.StringIO()
    scope: dict[str, object] = {"__name__": "__readme__"}
    with contextlib.redirect_stdout(printed):
        exec(compile(code, str(README), "exec"), scope)
    drivers: list[tuple[float, str, str]] = scope["drivers"]  # type: ignore[assignment]
    assert drivers[0][1] == "performant"
    assert drivers[1][1:] == ("safety", "critical-alarm") and drivers[1][0] == pytest.approx(10.0)
    # back to the performant controller only through a handover after the planner's answer
    assert all(d[1:] == ("performant", "handover-done") for d in drivers[2:3]), drivers
    assert scope["arbiter"].model_error is None  # type: ignore[attr-defined]


def test_configuration_doc_shows_the_default_config() -> None:
    """docs/configuration.md's default section is what `rta config default` prints."""
    from rta_sdk._config import default_config_text

    doc = (README.parent / "docs" / "configuration.md").read_text(encoding="utf-8")
    start = doc.index("## The default")
    block = doc[start:].split("```toml\n", 1)[1].split("\n```", 1)[0]
    assert block.strip() == default_config_text().strip()


def test_readme_rta_commands_parse() -> None:
    """Every `rta ...` line of the README's shell blocks is a valid command line."""
    import shlex

    from rta_sdk._cli import build_parser

    lines = [
        ln.split("#", 1)[0].strip()
        for block in blocks("bash")
        for ln in block.splitlines()
        if ln.strip().startswith("rta ")
    ]
    assert len(lines) >= 8
    parser = build_parser()
    for line in lines:
        argv = [a for a in shlex.split(line)[1:] if a != ">"]
        if "default" in argv and argv[:1] == ["config"]:
            argv = argv[:2]  # `rta config default > rta.toml`
        try:
            parser.parse_args(argv)
        except SystemExit as exc:  # argparse rejects the line
            raise AssertionError(f"README command does not parse: {line}") from exc


def test_every_relative_link_in_the_docs_resolves() -> None:
    """README, docs/, the changelog and the model cards: a relative link that points at
    nothing (docs/models.md's link to the model card did) fails here."""
    root = README.parent
    if not (root / "docs").is_dir():
        pytest.skip("docs/ is not shipped in the sdist")
    pages = [README, root / "CHANGELOG.md", *root.glob("docs/*.md"),
             *root.glob("rta_sdk/models/**/*.md")]
    # the sdist ships the docs' text but not the result tables and images (MANIFEST.in):
    # links into those folders are checked only where they are there (a checkout)
    absent = [d for d in (root / "docs" / "results", root / "docs" / "img") if not d.is_dir()]
    broken = []
    for md in pages:
        text = re.sub(r"```.*?```", "", md.read_text(encoding="utf-8"), flags=re.S)
        for link in re.findall(r"\]\(([^)\s]+)\)", text):
            target = link.split("#", 1)[0]
            if not target or link.startswith(("http:", "https:", "mailto:")):
                continue
            path = (md.parent / target).resolve()
            if any(path.is_relative_to(d.resolve()) for d in absent):
                continue
            if not path.exists():
                broken.append(f"{md.relative_to(root)}: {link}")
    assert len(pages) > 10 and not broken, broken


def _doc_command_lines(text: str) -> list[str]:
    """The `rta ...` command lines of a Markdown text's shell blocks: continuation lines
    joined, comments, environment assignments and everything after a pipe, redirect or
    `&&` dropped, optional `[...]` parts removed (the docs' notation for options)."""
    out = []
    for block in re.findall(r"```(?:bash|sh|console)\n(.*?)```", text, re.S):
        for ln in block.replace("\\\n", " ").splitlines():
            ln = ln.strip().removeprefix("$ ")
            ln = re.split(r"\s#\s|\s#$|^#", ln, maxsplit=1)[0]
            words = ln.split()
            while words and re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]):
                words = words[1:]  # RTA_TRUSTED_KEYS=... rta ...
            if not words or words[0] != "rta":
                continue
            cmd = " ".join(words)
            cmd = re.split(r"\s(?:\||&&|;|>|2>|&)\s?", cmd, maxsplit=1)[0]
            while re.search(r"\s\[[^\[\]]*\]", cmd):
                cmd = re.sub(r"\s\[[^\[\]]*\]", "", cmd)
            out.append(cmd)
    return out


def test_every_rta_command_in_the_docs_parses() -> None:
    """Every `rta ...` line of the docs' shell blocks (docs/*.md, examples' READMEs) is a
    command line today's parser accepts: a renamed option or subcommand fails here."""
    import shlex

    from rta_sdk._cli import build_parser

    root = README.parent
    files = sorted((root / "docs").glob("*.md")) + sorted((root / "examples").rglob("*.md"))
    parser = build_parser()
    bad = []
    n = 0
    for f in files:
        for line in _doc_command_lines(f.read_text(encoding="utf-8")):
            n += 1
            try:
                argv = shlex.split(line)[1:]
            except ValueError:
                bad.append(f"{f.name}: {line} (quoting)")
                continue
            try:
                with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(
                        io.StringIO()):
                    parser.parse_args(argv)
            except SystemExit as exc:
                if exc.code not in (0, None):  # --help exits 0
                    bad.append(f"{f.name}: {line}")
    assert n >= 40, n
    assert not bad, "\n".join(bad)
