"""The README is a short guide and docs/ holds the reference: sizes, links, no internal paths,
and docs/cli.md regenerated from the command's own parsers."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README] + sorted((ROOT / "docs").glob("*.md"))

sys.path.insert(0, str(ROOT / "tools"))
import cli_reference  # noqa: E402

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _links(text):
    """Targets of the Markdown links and images outside code."""
    text = _CODE.sub("", _FENCE.sub("", text))
    return _LINK.findall(text)


def test_link_finder_sees_links_and_skips_code():
    text = ("see [a](docs/a.md#x) and ![p](p.png \"title\")\n`[not](code.md)`\n"
            "```\n[nor](fence.md)\n```\n")
    assert _links(text) == ["docs/a.md#x", "p.png"]


def test_readme_is_a_short_guide():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) < 300, f"README.md has {len(lines)} lines; move reference text into docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files(page):
    missing = []
    for target in _links(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue  # a web address, or an anchor on the same page
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{page.relative_to(ROOT)} links to files that do not exist: {missing}"


_INTERNAL = re.compile(r"\.\./shared|/work\b|\bissues?\s*#?\s*\d|issue #|DESIGN\.md|design note", re.I)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_project_internal_references(page):
    found = [f"{n}: {line.strip()}" for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
             if _INTERNAL.search(line)]
    assert not found, (f"{page.relative_to(ROOT)} names things a user of the repository does not have "
                       f"(../shared, /work, issue numbers, a design note):\n" + "\n".join(found))


def test_internal_reference_pattern():
    for bad in ("data in ../shared/data", "see /work/shared", "issue 27", "Issue #12", "issues 11-19",
                "the design note"):
        assert _INTERNAL.search(bad), bad
    for fine in ("the library issues the warnings", "issued", "workers", "/workspace"):
        assert not _INTERNAL.search(fine), fine


def _every_action():
    from rgbnwarp.apps.cli import build_parser

    def walk(parser, path):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, f"{path} {name}")
            elif not isinstance(action, argparse._HelpAction):
                yield path, action

    yield from walk(build_parser(), "rgbnwarp")


def test_cli_page_names_every_flag_of_every_command():
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    sections = {m.group(1): m.start() for m in re.finditer(r"^## `([^`]+)`", text, re.M)}
    missing = []
    for path, action in _every_action():
        if path == "rgbnwarp":
            continue  # --version: in the page's introduction
        start = sections.get(path)
        if start is None:
            missing.append(path)
            continue
        end = min([s for s in sections.values() if s > start] + [len(text)])
        body = text[start:end]
        for flag in action.option_strings or [action.metavar or action.dest]:
            if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", body):
                missing.append(f"{path} {flag}")
    assert not missing, f"docs/cli.md does not mention: {missing}; run python tools/cli_reference.py"


def test_cli_page_is_what_the_parsers_say():
    page = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert page == cli_reference.render(), "docs/cli.md is out of date: run python tools/cli_reference.py"
