"""The documents stay true to the code: every command they show still parses, every link resolves.

* Every ``yoho ...`` line of a code block in the README, TRAINING.md, benchmarks/RESULTS.md and
  docs/ (not the log, docs/experiments.md, whose commands are records of their day) is parsed by
  the real parser, ``yoho.cli.build_parser``, without running it; a ``yoho ...`` inline in the
  prose must name a command and only options that command has.
* ``python benchmarks/X.py ...`` must name a script that defines every option given (and
  ``folds.py`` a recipe of benchmarks/recipes.json); ``make X`` a Makefile target; ``pip install '.[a,b]'`` extras of pyproject.toml.
* Names a ``python`` block imports or reads off an imported module must exist.
* The cheap commands run: ``yoho --help``, every command's ``--help``, ``yoho --version``,
  ``yoho dump-config`` (the demo runs in ``make demo`` and tests/test_pipeline.py).
* Every relative link and picture of every document resolves, anchors included.

A renamed flag, command, script, target or extra breaks this test, not a user's first try.
"""

from __future__ import annotations

import ast
import functools
import importlib
import json
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from yoho.cli import _subparsers, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
LOG = ROOT / "docs" / "experiments.md"
CURRENT = [ROOT / "README.md", ROOT / "TRAINING.md", ROOT / "benchmarks" / "RESULTS.md"] + [
    d for d in DOCS if d != LOG]
ALL_DOCS = CURRENT + [LOG]
COMMAND_LINE = re.compile(r"(\.venv/bin/)?((yoho|make|pip)( |$)|python benchmarks/)")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _blocks(path: Path) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block."""
    return [(m.group(1), m.group(2)) for m in FENCE.finditer(path.read_text())]


def _shell_lines(body: str) -> list[str]:
    """The command lines of a shell block: continuations joined, comments and blank lines gone."""
    joined = re.sub(r"\\\n\s*", " ", body)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _tokens(line: str) -> list[str]:
    lex = shlex.shlex(line, posix=True, punctuation_chars=False)
    lex.whitespace_split, lex.commenters = True, "#"
    return list(lex)


def _commands() -> list[tuple[str, list[str], bool]]:
    """(where, tokens, complete) of every command line: complete for code blocks, not for the
    inline spans of the prose (which may show a command's options without its arguments)."""
    found = []
    for path in CURRENT:
        text = path.read_text()
        for lang, body in _blocks(path):
            if lang in ("", "sh", "bash", "shell", "console"):
                for line in _shell_lines(body):
                    if COMMAND_LINE.match(line):
                        found.append((_rel(path), _tokens(line), True))
        prose = FENCE.sub("", text)
        for span in re.findall(r"`([^`]+)`", prose):
            span = " ".join(span.split())
            if COMMAND_LINE.match(span) and "..." not in span:
                found.append((_rel(path), _tokens(span), False))
    for where, toks, complete in found:
        if toks and toks[0].startswith(".venv/bin/"):
            toks[0] = toks[0][len(".venv/bin/"):]
    return found


COMMANDS = _commands()
PARSER = build_parser()
SUBPARSERS = _subparsers(PARSER)
RECIPES = json.loads((ROOT / "benchmarks" / "recipes.json").read_text())


def _strict_parser():
    """The real parser, without abbreviations: the documents must spell every option in full."""
    parser = build_parser()
    parser.allow_abbrev = False
    for sub in _subparsers(parser).values():
        sub.allow_abbrev = False
    return parser


def _options(parser) -> set[str]:
    opts = set()
    for action in parser._actions:
        opts.update(action.option_strings)
    return opts


def test_the_documents_show_commands():
    kinds = {toks[0] for _, toks, _ in COMMANDS if toks}
    assert {"yoho", "python", "make", "pip"} <= kinds
    assert sum(1 for _, toks, complete in COMMANDS if toks[:1] == ["yoho"] and complete) >= 30


def test_quick_start_is_two_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    assert _shell_lines(FENCE.search(section).group(2)) == ["make demo", "make test"]


@pytest.mark.parametrize("where,toks", [(w, t) for w, t, c in COMMANDS if t[:1] == ["yoho"] and c],
                         ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else v)
def test_yoho_command_parses(where, toks, capsys):
    parser = _strict_parser()
    if "--help" in toks or "-h" in toks or "--version" in toks:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args(toks[1:])
        assert exc.value.code == 0, f"{where}: {' '.join(toks)}"
        return
    try:
        parser.parse_args(toks[1:])
    except SystemExit:
        pytest.fail(f"{where}: `{' '.join(toks)}` does not parse: {capsys.readouterr().err.strip()}")


@pytest.mark.parametrize("where,toks", [(w, t) for w, t, c in COMMANDS if t[:1] == ["yoho"] and not c],
                         ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else v)
def test_yoho_inline_command_names_real_options(where, toks):
    sub = next((t for t in toks[1:] if not t.startswith("-")), None)
    if sub is None:
        unknown = [t for t in toks[1:] if t.startswith("--") and t not in _options(PARSER)]
    else:
        assert sub in SUBPARSERS or sub == "dump-config", f"{where}: no command {sub!r} in `{' '.join(toks)}`"
        opts = _options(SUBPARSERS[sub]) if sub in SUBPARSERS else set()
        unknown = [t.split("=")[0] for t in toks if t.startswith("--") and t.split("=")[0] not in opts]
    assert not unknown, f"{where}: `{' '.join(toks)}`: no such option {unknown}"


@functools.cache
def _script_options(script: Path) -> set[str]:
    """The options the script's own parser takes, read off its ``--help`` (options a helper adds
    count too)."""
    done = subprocess.run([sys.executable, str(script), "--help"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, f"{_rel(script)} --help failed: {done.stderr.strip()[-300:]}"
    return set(re.findall(r"(?<![\w-])(--[a-z0-9][a-z0-9-]*)", done.stdout)) | {"--help", "-h"}


def test_benchmark_scripts_take_the_options_shown():
    bad = []
    for where, toks, _ in COMMANDS:
        if toks[:1] != ["python"] or len(toks) < 2 or not toks[1].startswith("benchmarks/"):
            continue
        script = ROOT / toks[1]
        if not script.is_file():
            bad.append(f"{where}: no script {toks[1]}")
            continue
        opts = _script_options(script)
        bad += [f"{where}: {toks[1]} has no option {t}" for t in toks[2:]
                if t.startswith("--") and t.split("=")[0] not in opts]
        if toks[1] == "benchmarks/folds.py":  # a recipe is named in recipes.json
            bad += [f"{where}: no recipe {v} in benchmarks/recipes.json" for k, v in zip(toks, toks[1:])
                    if (k == "--recipe" and v not in RECIPES)
                    or (k == "--baseline" and v not in RECIPES and v != "none")]  # none: no comparison
    assert not bad, "\n".join(bad)


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([A-Za-z][\w.-]*):", makefile, re.M))
    bad = []
    for where, toks, _ in COMMANDS:
        if toks[:1] == ["make"] or (toks[:1] and "=" in toks[0] and toks[1:2] == ["make"]):
            args = toks[toks.index("make") + 1:]
            named = [a for a in args if "=" not in a and not a.startswith("-")]
            bad += [f"{where}: no make target {t}" for t in named if t not in targets]
    assert not bad, "\n".join(bad)


def test_pip_extras_exist():
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    bad = []
    for where, toks, _ in COMMANDS:
        if toks[:2] == ["pip", "install"]:
            for t in toks[2:]:
                m = re.fullmatch(r"\.\[([\w,-]+)\]", t)
                if m:
                    bad += [f"{where}: no extra {e}" for e in m.group(1).split(",") if e not in extras]
    assert not bad, "\n".join(bad)


def test_python_examples_name_real_things():
    bad = []
    for path in CURRENT:
        for lang, body in _blocks(path):
            if lang != "python":
                continue
            tree = ast.parse(body)
            modules = {}
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom):
                    mod = importlib.import_module(node.module)
                    bad += [f"{_rel(path)}: {node.module} has no {a.name}" for a in node.names
                            if not hasattr(mod, a.name)]
                elif isinstance(node, ast.Import):
                    for a in node.names:
                        modules[a.asname or a.name] = importlib.import_module(a.name)
            for node in ast.walk(tree):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                        and node.value.id in modules and not hasattr(modules[node.value.id], node.attr):
                    bad.append(f"{_rel(path)}: {node.value.id} has no {node.attr}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("argv", [["--help"], ["--version"]] + [[c, "--help"] for c in sorted(SUBPARSERS)])
def test_cheap_commands_run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip()


def test_dump_config_runs(capsys):
    assert main(["dump-config"]) == 0
    assert "[register]" in capsys.readouterr().out


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text())
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}


def _links(path: Path) -> list[str]:
    text = FENCE.sub("", path.read_text())
    text = re.sub(r"`[^`]*`", "", text)
    return re.findall(r"!?\[[^\]]*\]\(([^)\s]+)\)", text) + re.findall(r"<img [^>]*src=\"([^\"]+)\"", text)


@pytest.mark.parametrize("path", ALL_DOCS, ids=_rel)
def test_links_resolve(path):
    bad = []
    for link in _links(path):
        if re.match(r"[a-z]+:", link):
            continue
        target, _, anchor = link.partition("#")
        dest = (path.parent / target).resolve() if target else path
        if not dest.exists():
            bad.append(f"{link}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{link}: no heading #{anchor} in {dest.name}")
    assert not bad, f"{_rel(path)}:\n" + "\n".join(bad)


def test_results_keeps_the_suite_block():
    """benchmarks/suite.py rewrites the block between these markers; they must stay, once each."""
    import sys
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from evidence.report import MARK_BEGIN, MARK_END
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    assert text.count(MARK_BEGIN) == 1 and text.count(MARK_END) == 1
    assert text.index(MARK_BEGIN) < text.index(MARK_END)


def test_the_log_opens_with_what_was_tried():
    text = LOG.read_text()
    first = re.search(r"^## (.+)$", text, re.M).group(1)
    assert first == "What was tried"
    table = text.split("## What was tried", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| change |")]
    assert len(rows) >= 26  # every row of the table TRAINING.md kept until 2026-12-21
