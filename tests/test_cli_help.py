"""The command line agrees with its own documentation: every ``--help`` example runs, and README.md
lists every registered method with its description.

An example is a line of an ``examples:`` section of a command's ``--help`` that starts with
``envmap-compare ``. Each runs through :func:`compare.cli.main` (shell globs expanded, ``#``
comments dropped) in a temporary folder holding ``scenes/`` (the shipped scenes) and
``my_methods.py`` (the plug-in the examples load with ``--plugin my_methods:MINE``, written as the
README shows one). The examples of the commands that render ray-traced references (report,
sweep, check, groundtruth, score, fit) or time the renderer (bench) take minutes together and are slow tests;
the others run in seconds. ``score``'s examples score the ``out.exr`` that ``render``'s second
example writes, made first.
"""

import argparse
import glob
import json
import re
import shlex
from pathlib import Path

import pytest

from compare import cli
from envmap_core import methods as registry

REPO = Path(__file__).resolve().parent.parent
PROG = "envmap-compare"
SLOW_COMMANDS = {"report", "sweep", "check", "groundtruth", "bench", "score", "fit"}
PLUGIN = '''from envmap_core.methods import Method, distant_radiance

MINE = Method(name="mine", description="per_pixel_eye under my own name", radiance=distant_radiance)
'''
README_BLOCK = re.compile(r"<!-- methods: begin .*?-->\n(.*?)<!-- methods: end -->", re.S)


def _parsers(parser: argparse.ArgumentParser, path=()):
    """(command path, parser) of the parser and every subcommand below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _examples(help_text: str) -> list[str]:
    """The example command lines of a --help text: its ``examples:`` section's lines starting ``envmap-compare ``."""
    lines = help_text.splitlines()
    if "examples:" not in lines:
        return []
    section = lines[lines.index("examples:") + 1:]
    return [line.strip() for line in section if line.strip().startswith(f"{PROG} ")]


def _all_examples() -> dict[str, list[str]]:
    """Examples by command (the first word after the program; ``envmap-compare`` itself: its own)."""
    out: dict[str, list[str]] = {}
    for _, parser in _parsers(cli.build_parser()):
        for line in _examples(parser.format_help()):
            words = shlex.split(line, comments=True)
            if line not in out.get(words[1], []):      # the same example under two --help texts runs once
                out.setdefault(words[1], []).append(line)
    return out


EXAMPLES = _all_examples()


@pytest.fixture
def example_folder(tmp_path, monkeypatch, groundtruth_cache):
    """A folder with ``scenes/`` and ``my_methods.py``, made the current one, the session's ground-truth
    cache as ``$ENVMAP_CACHE`` (the examples share references; keyed by content, so no result moves);
    the registry is put back after."""
    monkeypatch.setenv("ENVMAP_CACHE", str(groundtruth_cache))
    (tmp_path / "scenes").symlink_to(REPO / "scenes", target_is_directory=True)
    (tmp_path / "my_methods.py").write_text(PLUGIN)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    before = set(registry.names())
    yield tmp_path
    for name in set(registry.names()) - before:
        registry.unregister(name)


def _argv(line: str, folder: Path) -> list[str]:
    argv = []
    for word in shlex.split(line, comments=True)[1:]:
        expanded = sorted(glob.glob(word, root_dir=folder)) if any(c in word for c in "*?[") else [word]
        assert expanded, f"{line}: {word!r} matches no file"
        argv += expanded
    return argv


def test01_every_command_has_examples_and_each_names_a_command():
    """Independent of the parser's own code: the commands argparse registers. A command added
    without an ``examples:`` section, or an example naming a command that does not exist, fails."""
    parser = cli.build_parser()
    commands = {path[0] for path, _ in _parsers(parser) if path}
    documented = {path[0] for path, p in _parsers(parser) if len(path) == 1 and _examples(p.format_help())}
    assert documented == commands
    assert set(EXAMPLES) <= commands and sum(map(len, EXAMPLES.values())) >= 2 * len(commands)
    for line in (e for lines in EXAMPLES.values() for e in lines):     # each parses (nothing runs)
        try:
            cli.build_parser().parse_args(_argv(line, REPO))
        except cli._UsageError as error:
            pytest.fail(f"{line}: {error}")


@pytest.mark.parametrize("command", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_COMMANDS else c
                                     for c in sorted(EXAMPLES)])
def test02_every_help_example_runs(command, example_folder, capsys):
    """Each example of ``command``, in its order (check's ``--update`` writes the file the next one
    reads), exits 0. The plausible bug: an example naming a parameter no method declares
    (``--param steps=16``), a file that is not shipped, or an option a command lost."""
    if command == "score":          # its examples score an image render's example writes
        assert cli.main(_argv(next(e for e in EXAMPLES["render"] if e.endswith("-o out.exr")), example_folder)) == 0
    for line in EXAMPLES[command]:
        rc = cli.main(_argv(line, example_folder))
        err = capsys.readouterr().err
        assert rc == 0, f"{line}: exit {rc}\n{err[-2000:]}"


def _method_lines(listed: list[dict]) -> str:
    """README.md's method list, one line per method, from ``envmap-compare methods --json``."""
    lines = []
    for m in listed:
        needs = f"; needs {', '.join(m['needs'])}" if m["needs"] else ""
        params = f" Parameters: {', '.join(p['name'] for p in m['params'])}." if m["params"] else ""
        lines.append(f"- `{m['name']}` ({m['family']}; changes {', '.join(m['materials'])}{needs}): "
                     f"{m['description']}.{params}\n")
    return "".join(lines)


def test03_readme_lists_every_registered_method_with_its_description(capsys):
    """Independent of the README's author: the registry, as ``envmap-compare methods --json`` prints
    it. A method registered (or renamed, or re-described) without the README's list following fails;
    the message holds the block to paste between the markers."""
    assert cli.main(["methods", "--json"]) == 0
    listed = [m for m in json.loads(capsys.readouterr().out) if m["source"] is None]   # the built-in ones
    assert len(listed) >= 10
    found = README_BLOCK.search((REPO / "README.md").read_text())
    assert found, "README.md has no <!-- methods: begin ... --> ... <!-- methods: end --> block"
    expected = _method_lines(listed)
    assert found.group(1) == expected, f"README.md's method list differs from the registry; it should read:\n{expected}"
