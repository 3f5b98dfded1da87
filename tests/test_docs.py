"""The docs show only `llmdrone` commands that the CLI's own parser accepts, and the README stays short.

Each `llmdrone` command in a fenced code block of README.md, docs/*.md, bench/README.md or
actors/vision/models/README.md goes through `llmdrone.cli.build_parser().parse_args`, which checks
its subcommand, options, choices and typed values (endpoints, for example) without running it.

Which lines are commands:

- Only fenced blocks are read (``` or ~~~, indented inside a list or not). In a block tagged
  bash, sh, shell or zsh every line is a shell line, a leading `$ ` prompt optional. In any other
  block (console, text, toml, or none) only lines that start with `$ ` are: the rest is output.
- A line that ends in a backslash goes on on the next line; `#` starts a comment.
- A line is split into simple commands at `;`, `&&`, `||`, `|` and `&`; a redirection (`>FILE`)
  and its target are dropped. A simple command is an `llmdrone` command when its program is
  `llmdrone` or a path to it (`.venv/bin/llmdrone`), after any `VAR=value` assignments, the shell
  words `until`, `while`, `if`, `then`, `do`, `time` or `!`, and `nice [-n N]` or `env`.
- A placeholder in angle brackets stands for its name: `runs/<timestamp>/build.mcap` is checked
  as `runs/timestamp/build.mcap`, `tcp/<router>:7447` as `tcp/router:7447`. An optional part in
  square brackets that starts with a dash, `[--pad my-pad.toml]`, is checked both with its contents
  and without it.

A command that makes the parser exit with a non-zero status fails the test, naming the file, the
line and the command; `--help` (exit status 0) is fine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from llmdrone.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MAX_LINES = 200
SOURCES = (
    README,
    *sorted((ROOT / "docs").glob("*.md")),
    ROOT / "bench" / "README.md",
    ROOT / "actors" / "vision" / "models" / "README.md",
)
SHELL_LANGUAGES = frozenset({"bash", "sh", "shell", "zsh"})
PROMPT = "$ "
FENCE = re.compile(r"^\s*(?P<fence>`{3,}|~{3,})\s*(?P<language>[\w+-]*)")
PLACEHOLDER = re.compile(r"<([A-Za-z][\w.-]*)>")
OPTIONAL = re.compile(r"\[(-[^\[\]]*)\]")
ASSIGNMENT = re.compile(r"^[A-Za-z_]\w*=")
SHELL_WORDS = frozenset({"until", "while", "if", "then", "do", "time", "!"})
PUNCTUATION = "();<>|&"


@dataclass(frozen=True)
class DocCommand:
    where: str
    """The file and line the command starts on, as `docs/commands.md:62`."""
    text: str
    """The shell line as checked: continuations joined, placeholders and optional parts resolved."""
    argv: tuple[str, ...]
    """What follows `llmdrone`."""


def shell_lines(text: str) -> Iterator[tuple[int, str]]:
    """Each shell line of the fenced blocks in a markdown text, with the number of its first line."""
    fence = ""
    language = ""
    pending: list[str] = []
    start = 0
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not fence:
            opening = FENCE.match(line)
            if opening:
                fence, language = opening["fence"], opening["language"].lower()
            continue
        if not pending and len(stripped) >= len(fence) and stripped == fence[0] * len(stripped):
            fence = ""
            continue
        if pending:
            pending.append(stripped)
        elif stripped.startswith(PROMPT):
            pending, start = [stripped.removeprefix(PROMPT)], number
        elif language in SHELL_LANGUAGES and stripped:
            pending, start = [stripped], number
        else:
            continue
        if pending[-1].endswith("\\"):
            pending[-1] = pending[-1].removesuffix("\\")
            continue
        yield start, " ".join(part.strip() for part in pending)
        pending = []
    if pending:
        yield start, " ".join(part.strip() for part in pending)


def simple_commands(line: str) -> Iterator[list[str]]:
    """The words of each simple command on a shell line, redirections left out."""
    lexer = shlex.shlex(line, posix=True, punctuation_chars=PUNCTUATION)
    lexer.whitespace_split = True
    words: list[str] = []
    redirected = False
    for token in lexer:
        if redirected:
            redirected = False
        elif token and all(char in PUNCTUATION for char in token):
            if "<" in token or ">" in token:
                redirected = True
            else:
                yield words
                words = []
        else:
            words.append(token)
    yield words


def llmdrone_argv(words: list[str]) -> list[str] | None:
    """What follows the program of a simple command when that program is llmdrone, else None."""
    at = 0
    while at < len(words):
        word = words[at]
        if word in SHELL_WORDS or word == "env" or ASSIGNMENT.match(word):
            at += 1
        elif word == "nice":
            at += 1
            if at < len(words) and words[at] == "-n":
                at += 2
            elif at < len(words) and re.fullmatch(r"-\d+", words[at]):
                at += 1
        else:
            break
    if at < len(words) and Path(words[at]).name == "llmdrone":
        return words[at + 1 :]
    return None


def commands_in(source: str, text: str) -> Iterator[DocCommand]:
    """Every llmdrone command in a markdown text; `source` names the text in `where`."""
    for number, line in shell_lines(text):
        line = PLACEHOLDER.sub(r"\1", line)
        variants = dict.fromkeys([OPTIONAL.sub(r"\1", line), OPTIONAL.sub("", line)])
        for variant in variants:
            for words in simple_commands(variant):
                argv = llmdrone_argv(words)
                if argv is not None:
                    yield DocCommand(f"{source}:{number}", " ".join(variant.split()), tuple(argv))


def documented_commands() -> list[DocCommand]:
    return [
        command
        for path in SOURCES
        if path.exists()
        for command in commands_in(str(path.relative_to(ROOT)), path.read_text())
    ]


def parse_error(parser: argparse.ArgumentParser, argv: tuple[str, ...]) -> str | None:
    """Why the parser refuses argv (its last line on stderr), or None if it accepts it."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(list(argv))
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            said = stderr.getvalue().strip().splitlines()
            return said[-1] if said else f"exit status {exit_.code}"
    return None


COMMANDS = documented_commands()


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return build_parser()


def test_every_doc_that_is_read_is_there() -> None:
    missing = [str(path.relative_to(ROOT)) for path in SOURCES if not path.exists()]
    assert not missing, f"missing: {missing}"


def test_the_docs_show_commands_to_check() -> None:
    files = {command.where.rsplit(":", 1)[0] for command in COMMANDS}
    assert len(COMMANDS) >= 20, COMMANDS
    assert {"README.md", "docs/commands.md", "docs/getting-started.md"} <= files, files


@pytest.mark.parametrize("command", COMMANDS, ids=[command.where for command in COMMANDS])
def test_every_documented_command_parses(command: DocCommand, parser: argparse.ArgumentParser) -> None:
    error = parse_error(parser, command.argv)
    assert error is None, f"{command.where}: `{command.text}` does not parse: {error}"


def test_the_conventions_find_each_command_and_only_commands(parser: argparse.ArgumentParser) -> None:
    text = "\n".join(
        [
            "llmdrone up --outside-a-block",
            "```sh",
            "ANTHROPIC_API_KEY=key .venv/bin/llmdrone up --no-such-flag   # a comment",
            "llmdrone actor drone --uri radio://0/80/2M/E7E7E7E7E7 [--pad my-pad.toml] \\",
            "    --connect tcp/<router>:7447",
            "until llmdrone status --count 1 >/dev/null; do sleep 1; done",
            "pip install -e '.[train]'",
            "```",
            "",
            "1. In a list:",
            "",
            "    ```console",
            "    $ nice -n 10 llmdrone inspect runs/<timestamp>/build.mcap",
            "    llmdrone up --this-is-output",
            "    ```",
            "",
            "```toml",
            'drone = ["--uri", "radio://0/80/2M/E7E7E7E7E7"]',
            "```",
        ]
    )
    found = list(commands_in("example.md", text))
    uri = ("--uri", "radio://0/80/2M/E7E7E7E7E7")
    router = ("--connect", "tcp/router:7447")
    assert [(command.where, command.argv) for command in found] == [
        ("example.md:3", ("up", "--no-such-flag")),
        ("example.md:4", ("actor", "drone", *uri, "--pad", "my-pad.toml", *router)),
        ("example.md:4", ("actor", "drone", *uri, *router)),
        ("example.md:6", ("status", "--count", "1")),
        ("example.md:13", ("inspect", "runs/timestamp/build.mcap")),
    ]
    errors = [parse_error(parser, command.argv) for command in found]
    assert errors[0] is not None and "unrecognized arguments: --no-such-flag" in errors[0]
    assert errors[1:] == [None] * 4


def test_the_readme_is_a_front_door() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines, more than {README_MAX_LINES}: move the detail into docs/"
    )
