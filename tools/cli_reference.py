"""Write docs/cli.md, the reference of every ``rgbnwarp`` command, from the real parsers.

Every subcommand's description, usage line and option table are read from
:func:`rgbnwarp.apps.cli.build_parser`, so the page says what ``rgbnwarp COMMAND --help`` says.
``tests/test_docs.py`` regenerates the page and compares: after changing a flag, run

    .venv/bin/python tools/cli_reference.py            # rewrites docs/cli.md
    .venv/bin/python tools/cli_reference.py --check    # exit 1 if docs/cli.md is stale
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "cli.md"
WIDTH = 100  # usage lines wrapped at a fixed width, whatever the terminal

HEAD = """\
# Every command (`rgbnwarp COMMAND --help`)

This page is generated from the command's own parsers by `tools/cli_reference.py` (a test checks
that it is up to date), so it says exactly what `--help` says. What the commands are for and how
they fit together: the [README](../README.md); the files they read and write:
[formats.md](formats.md); input folders: [folders.md](folders.md); every bound on a value:
[limits.md](limits.md).

Every command exits with status 0 on success and 2 on bad input (one line, `rgbnwarp: error:
...`, nothing written), and with 130 when interrupted (Ctrl-C: `rgbnwarp: interrupted`; what it
was writing is left out, earlier outputs stay as they were). `rgbnwarp --version` prints the
version; `python -m rgbnwarp` works like `rgbnwarp`.
"""


def _subparsers(parser):
    """(name, parser) of the parser's subcommands, in the order --help lists them."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            seen = set()
            for choice in action._choices_actions:
                sub = action.choices[choice.dest]
                if id(sub) not in seen:
                    seen.add(id(sub))
                    yield choice.dest, sub, choice.help


def _cell(text):
    return " ".join(str(text).split()).replace("|", "\\|")


def _flag_cell(action):
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(action.option_strings)
    if action.nargs == 0:
        return f"`{names}`"
    metavar = action.metavar
    if metavar is None and action.choices is not None:
        metavar = "{" + ",".join(str(c) for c in action.choices) + "}"
    if metavar is None:
        metavar = action.dest.upper()
    return f"`{names} {metavar}`"


def _section(path, parser, summary):
    parser.formatter_class = functools.partial(parser.formatter_class, width=WIDTH)
    formatter = parser._get_formatter()
    lines = [f"## `{path}`", ""]
    if summary:
        lines += [_cell(summary[0].upper() + summary[1:]) + ".", ""]
    if parser.description and _cell(parser.description) != _cell(summary or ""):
        lines += ["```text", parser.description.strip("\n"), "```", ""]
    lines += ["```text", parser.format_usage().strip(), "```", ""]
    rows = [a for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]
    if rows:
        lines += ["| argument | meaning |", "|---|---|"]
        for action in rows:
            if action.help == argparse.SUPPRESS:
                continue
            lines.append(f"| {_flag_cell(action)}{' (required)' if action.required and action.option_strings else ''} "
                         f"| {_cell(formatter._expand_help(action)) if action.help else ''} |")
        lines.append("")
    if parser.epilog:
        lines += ["```text", parser.epilog.strip("\n"), "```", ""]
    out = ["\n".join(lines)]
    for name, sub, text in _subparsers(parser):
        out += _section(f"{path} {name}", sub, text)
    return out


def render():
    """The text of docs/cli.md."""
    from rgbnwarp.apps.cli import build_parser

    root = build_parser()
    commands = list(_subparsers(root))
    toc = ["| command | what it does |", "|---|---|"]
    toc += [f"| [`rgbnwarp {n}`](#rgbnwarp-{n}) | {_cell(t)} |" for n, _, t in commands]
    parts = [HEAD, "\n".join(toc) + "\n"]
    for name, sub, text in commands:
        parts += _section(f"rgbnwarp {name}", sub, text)
    return "\n".join(parts).rstrip("\n") + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description="write docs/cli.md from the rgbnwarp parsers")
    p.add_argument("--check", action="store_true", help="exit 1 if docs/cli.md is not up to date")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        if not PAGE.exists() or PAGE.read_text(encoding="utf-8") != text:
            print(f"{PAGE} is out of date: run python tools/cli_reference.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text, encoding="utf-8")
    print(f"wrote {PAGE} ({text.count(chr(10))} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
