"""The documentation site builds strictly (every page, link, API and CLI page; a warning fails it), the
README points only at pages that exist, every command the pages show parses, and their runnable examples
print what the pages show."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = tmp_path / "site"
    cli = (site / "reference" / "cli" / "index.html").read_text(encoding="utf-8")
    # the CLI page is generated from the commands themselves: every one of them is on it
    from optivib.cli.main import COMMANDS

    assert all(f'id="optivib-{name}"' in cli for name in COMMANDS)
    api = (site / "reference" / "api" / "measure" / "index.html").read_text(encoding="utf-8")
    assert "measure_video" in api and "MeasureConfig" in api  # from the numpydoc docstrings
    assert "fonts.googleapis" not in (site / "index.html").read_text(encoding="utf-8")  # works offline


def test_the_readme_is_short_and_its_links_exist():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.encode()) <= 10_000
    for target in re.findall(r"\]\(((?!https?://)[^)#]+)", text):
        assert (ROOT / target).exists(), target


# ---------------------------------------------------------------------------------- documented commands
def _continued(lines: list[str], i: int, line: str) -> tuple[str, int]:
    """``line`` joined with the lines after it (from index ``i``) while it ends in ``\\``; the next index."""
    while line.rstrip().endswith("\\") and i < len(lines):
        line = line.rstrip()[:-1] + " " + lines[i].strip()
        i += 1
    return line, i


_PLACEHOLDER = re.compile(r"\[|\]|\||\.\.\.|…|^[A-Z][A-Z0-9_.]*$|=[A-Z][A-Z0-9_]*$")


def documented_commands() -> list[tuple[str, list[str]]]:
    """Every ``optivib …`` command in a code block of the README and the docs, as (where, tokens).

    Code blocks are fenced or indented by four spaces; ``\\`` continues a line; shell comments and
    ``&&``/``;`` chains are split off; a leading ``$ `` or ``.venv/bin/`` is dropped."""
    import shlex

    found = []
    for md in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        lines = md.read_text(encoding="utf-8").splitlines()
        fenced = False
        i = 0
        while i < len(lines):
            line, lineno = lines[i], i + 1
            i += 1
            if line.lstrip().startswith("```"):
                fenced = not fenced
                continue
            if not (fenced or line.startswith("    ")):
                continue
            line, i = _continued(lines, i, line)
            lexer = shlex.shlex(line.strip().removeprefix("$ "), posix=True, punctuation_chars=";&|")
            lexer.whitespace_split = True
            lexer.commenters = "#"
            try:
                tokens = list(lexer)
            except ValueError:  # not shell (a YAML or Python block)
                continue
            command: list[str] = []
            for tok in [*tokens, "&&"]:
                if tok in ("&&", ";", "||"):
                    if command and command[0].rsplit("/", 1)[-1] == "optivib":
                        found.append((f"{md.relative_to(ROOT)}:{lineno}", command[1:]))
                    command = []
                elif tok != "|" or command[:1] != ["optivib"]:
                    command.append(tok)
    return found


def _check_command(tokens: list[str]) -> None:
    """Parse ``tokens`` as the real click commands do: the command, every option and the number of values
    must exist, values must convert (numbers, choices), required arguments be there.  Paths are not
    opened.  A synopsis (``[--noise 2]``, ``VIDEO``, ``A|B``, ``...``) is checked for its option names only."""
    import click

    from optivib.cli.main import cli

    group_ctx = click.Context(cli)
    while tokens and tokens[0].startswith("-"):
        assert tokens[0] in ("-v", "-vv", "-q", "-qq", "--version", "--help"), tokens[0]
        tokens = tokens[1:]
    cmd, args, ctx = cli, tokens, group_ctx
    while isinstance(cmd, click.Group):  # optivib station record …
        assert args, "no subcommand"
        name, args = args[0], args[1:]
        sub = cmd.get_command(ctx, name)
        assert sub is not None, f"no command {name!r}"
        cmd, ctx = sub, click.Context(sub, info_name=name, parent=ctx)
    names = {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)} | {"--help"}
    if any(_PLACEHOLDER.search(a) for a in args):
        for a in args:
            for opt in re.findall(r"(?:^|\[)(--?[a-z][a-z0-9-]*)", a):
                assert opt in names, f"{ctx.info_name}: no option {opt}"
        return
    parser = cmd.make_parser(ctx)
    try:
        values, extra, _ = parser.parse_args(args=list(args))
    except click.UsageError as exc:
        raise AssertionError(f"{ctx.info_name}: {exc.format_message()}") from None
    assert not extra, f"{ctx.info_name}: unexpected arguments {extra}"
    for p in cmd.params:
        raw = values.get(p.name)
        if raw is None or raw == () or type(raw).__module__.startswith("click"):  # not given (click 8.2: UNSET)
            assert not p.required or "--help" in args, f"{ctx.info_name}: {p.get_error_hint(ctx)} missing"
            continue
        if not isinstance(p.type, (click.Path, click.File)):
            try:
                p.type_cast_value(ctx, raw)
            except click.BadParameter as exc:
                raise AssertionError(f"{ctx.info_name} {p.get_error_hint(ctx)}: {exc.format_message()}") from None


def test_documented_commands_parse():
    """Every command the README and the docs show runs past click's parser (issue 16: documented commands
    checked by a test): a renamed option, a removed command or a wrong choice in a page fails here."""
    commands = documented_commands()
    assert len(commands) > 40  # the extraction finds the pages' commands (63 today)
    failures = []
    for where, tokens in commands:
        try:
            _check_command(tokens)
        except AssertionError as exc:
            failures.append(f"{where}: optivib {' '.join(tokens)}\n    {exc}")
    assert not failures, "\n".join(failures)


def test_the_command_check_can_fail():
    for bad, why in [(["trak", "v.mp4"], "no command"), (["track", "v.mp4", "--bord", "3x3"], "No such option"),
                     (["spectrum", "t.csv", "--window", "triangle"], "window"),
                     (["plan", "--distance", "x"], "distance"), (["report"], "missing"), (["plan", "[--nois 2]"], "no option --nois"),
                     (["station", "recrd"], "no command"), (["report", "a", "b"], "unexpected")]:
        with pytest.raises(AssertionError, match=why):
            _check_command(bad)


def documented_sessions() -> list[tuple[str, str, str]]:
    """The runnable examples of the docs: a code-block line ``$ optivib …`` (``\\`` continues it) and the
    output shown under it, up to the next ``$`` line, a blank line or the block's end: (where, command, want)."""
    found = []
    for md in sorted((ROOT / "docs").rglob("*.md")):
        lines = md.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            line = lines[i]
            i += 1
            if not line.startswith("    $ optivib "):
                continue
            where = f"{md.relative_to(ROOT)}:{i}"
            command, i = _continued(lines, i, line[6:])
            want = []
            while i < len(lines) and lines[i].startswith("    ") and not lines[i].startswith("    $ "):
                want.append(lines[i][4:])
                i += 1
            found.append((where, command, "\n".join(want) + "\n"))
    return found


def test_documented_examples_print_what_the_docs_show(tmp_path):
    """Doctest for the CLI (issue 16): each ``$ optivib …`` example of the docs runs, from a folder where
    ``tests/`` is the repository's, and prints what the page shows (``...`` matches anything, whitespace
    runs are one space: doctest's ELLIPSIS and NORMALIZE_WHITESPACE)."""
    import doctest
    import shlex

    sessions = documented_sessions()
    assert len(sessions) >= 3
    (tmp_path / "tests").symlink_to(ROOT / "tests", target_is_directory=True)
    checker = doctest.OutputChecker()
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    for where, command, want in sessions:
        proc = subprocess.run([sys.executable, "-m", "optivib.cli.main", *shlex.split(command)[1:]], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, f"{where}: {command}\n{proc.stderr}"
        assert checker.check_output(want, proc.stdout, flags), \
            f"{where}: {command}\n" + checker.output_difference(doctest.Example(command, want), proc.stdout, flags)
