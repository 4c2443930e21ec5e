"""The docs check (``make docs-check``; part of ``make test``): no command on README.md or
docs/*.md rots, no link dangles, the README stays a newcomer's page.

What it reads (docs/README.md says the same for the pages' authors):

* fenced ``bash`` / ``sh`` / ``shell`` blocks: commands, one a line (``\\`` continues a line,
  ``#`` starts a comment, leading ``VAR=value`` assignments are dropped); in ``console`` blocks
  only the lines starting with ``$ `` are commands.  Each command must match a rule:

  - ``gaac run ...``: run in-process with ``--dry-run`` appended (resolves the config, checks
    the env and the sizes, prints; nothing runs), exit code 0.  With ``--resume`` or
    ``--from-minari`` (a run folder or dataset a page can only name) it is parsed instead;
  - ``gaac COMMAND ...``: parsed by the command's own tyro dataclass (flags, types, choices);
  - ``gaac --version`` / ``gaac --help``: run, exit code 0;
  - ``python benchmarks/X.py ...``: the script exists and each ``--flag`` of the line is in its
    ``--help`` (one helper process asks every script; a script without an argument parser
    may be named only without flags, since ``--help`` would run it);
  - ``python -m pytest FILES``: the files exist; ``make TARGET``: the Makefile has it;
    ``pip install ... '.[EXTRAS]'`` / ``'gaac[EXTRAS]'``: pyproject.toml defines each extra;
  - anything else fails, naming the line: add a rule here or tag the block ``text``.

* fenced ``text`` blocks (synopses with ``[optional]`` parts and placeholders): each line
  starting with ``gaac COMMAND`` (indented lines continue it) has its ``--flags`` checked
  against ``gaac COMMAND --help``; inline code starting with ``gaac COMMAND`` or
  ``python benchmarks/`` gets the same flag check, and inline code starting with ``--`` names
  flags of some gaac command or benchmark script;
* fenced ``python`` blocks: compiled, their imports executed; ``yaml`` / ``json`` blocks are
  data, and a block with no tag or another one fails; inline code never crosses a line end;
* every ``gaac.module.name`` in backticks resolves, unless ``→`` follows it (a former name);
  every backticked ``benchmarks/``, ``tests/``, ``src/`` or ``docs/`` path exists;
* every relative link resolves to a file of the repository, and its ``#anchor`` to a heading;
* a paragraph (with the table that follows it) that names ``git show REV:PATH`` tells of
  code that was removed: REV:PATH must exist in git, its backticked paths are looked up at REV,
  and its ``--flags`` may be flags of REV (a field of REV's ``src/gaac/config.py``) instead of
  today's; every benchmark script deleted since REV is named so on some page;
* ``python benchmarks/run.py STUDY``: STUDY is one of the runner's studies; each study has its
  page ``docs/studies/STUDY.md``, which links its ``benchmarks/results/STUDY.md``;
* README.md has at most 100 lines, 900 words and no line over 120 characters; every other page
  at most 300 lines, a study page at most 200; no file of the repository (tracked, or new and
  not ignored) names the folder outside it that held the project's specification.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import importlib
import io
import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
import tyro

ROOT = Path(__file__).resolve().parents[1]
PAGES = [
    ROOT / "README.md",
    ROOT / "CHANGELOG.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "docs" / "studies").glob("*.md")),
]
README_MAX_LINES, README_MAX_WORDS, README_MAX_WIDTH = 100, 900, 120
PAGE_MAX_LINES, STUDY_PAGE_MAX_LINES = 300, 200
RUNNER = "benchmarks/run.py"
SHELL_TAGS = {"bash", "sh", "shell", "console"}
FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)
FLAG = re.compile(r"(?<![\w-])--[A-Za-z][\w.-]*")
ENV_ASSIGN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


@dataclass(frozen=True)
class Command:
    page: str
    line: int
    text: str
    kind: str  # "shell": run or parse; "synopsis": flag names only

    def __str__(self) -> str:
        return f"{self.page}:{self.line}: {self.text}"


def fenced_blocks(page: Path) -> list[tuple[str, int, str]]:
    """(tag, line number of the block's first line, body) of every fenced block."""
    text = page.read_text(encoding="utf-8")
    return [
        (m.group(1).lower(), text.count("\n", 0, m.start(2)) + 1, m.group(2))
        for m in FENCE.finditer(text)
    ]


def shell_commands(tag: str, start: int, body: str, page: str) -> list[Command]:
    out: list[Command] = []
    pending, first = "", start
    for k, raw in enumerate(body.splitlines()):
        line = raw.rstrip()
        if tag == "console" and not pending:
            if not line.startswith("$ "):
                continue
            line = line[2:]
        if not pending:
            first = start + k
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        full = (pending + line).strip()
        pending = ""
        if full and not full.startswith("#"):
            out.append(Command(page, first, full, "shell"))
    return out


def synopsis_commands(start: int, body: str, page: str) -> list[Command]:
    out: list[Command] = []
    for k, line in enumerate(body.splitlines()):
        if line.startswith("gaac "):
            out.append(Command(page, start + k, line.strip(), "synopsis"))
        elif line[:1].isspace() and out and line.strip():
            last = out[-1]
            out[-1] = Command(page, last.line, f"{last.text} {line.strip()}", "synopsis")
    return out


def inline_code(page: Path) -> list[tuple[int, str, str]]:
    """(line, span, text after the span) of every inline code span outside fenced blocks."""
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), page.read_text(encoding="utf-8"))
    return [
        (text.count("\n", 0, m.start()) + 1, m.group(1), text[m.end() : m.end() + 3])
        for m in re.finditer(r"`([^`\n]+)`", text)
    ]


def all_commands() -> list[Command]:
    out: list[Command] = []
    for page in PAGES:
        for tag, start, body in fenced_blocks(page):
            if tag in SHELL_TAGS:
                out += shell_commands(tag, start, body, rel(page))
            elif tag == "text":
                out += synopsis_commands(start, body, rel(page))
        for line, span, _ in inline_code(page):
            if re.match(r"(gaac [a-z-]+|(\w+=\S+ )*python benchmarks/\S+\.py)", span):
                out.append(Command(rel(page), line, span, "synopsis"))
    return out


COMMANDS = all_commands()


def argv_of(cmd: Command) -> list[str]:
    """The words of a command, without leading VAR=value assignments and a .venv/bin/ prefix."""
    if cmd.kind == "synopsis":
        words = cmd.text.split("#")[0].split()
    else:
        words = shlex.split(cmd.text, comments=True)
    while words and ENV_ASSIGN.match(words[0]):
        words = words[1:]
    if words and words[0].startswith(".venv/bin/"):
        words[0] = words[0].removeprefix(".venv/bin/")
    return words


# ---------------------------------------------------------------------------- gaac commands


def _arg_classes() -> dict[str, type]:
    from gaac.cli import EvalArgs
    from gaac.cli.grid import AblateArgs, BenchmarkArgs, ReportArgs, SweepArgs
    from gaac.cli.tools import ExportArgs, PlayArgs

    return {
        "eval": EvalArgs,
        "benchmark": BenchmarkArgs,
        "ablate": AblateArgs,
        "sweep-eta": SweepArgs,
        "report": ReportArgs,
        "export": ExportArgs,
        "play": PlayArgs,
    }


def test_every_gaac_command_has_a_parse_rule():
    from gaac.cli import COMMANDS as CLI_COMMANDS

    assert set(_arg_classes()) | {"run"} == set(CLI_COMMANDS)


def parse_only(cls, args: list[str], default=None) -> None:
    """Parse ``args`` with a command's tyro dataclass; fail with tyro's message if refused."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stdout(err), contextlib.redirect_stderr(err):
            tyro.cli(cls, args=args, default=default)
    except SystemExit as exc:
        pytest.fail(f"refused by the parser (exit {exc.code}):\n{err.getvalue()[-2000:]}")


def check_gaac(cmd: Command, argv: list[str], capsys) -> None:
    from gaac.cli import main

    if len(argv) == 1 or argv[1].startswith("-"):
        assert main(argv[1:]) == 0, f"{cmd}: exit code not 0"
        return
    command, rest = argv[1], argv[2:]
    if command != "run":
        parse_only(_arg_classes()[command], rest)
        return
    if any(a.split("=")[0] in ("--resume", "--from-minari") for a in rest):
        from gaac.cli import RunArgs
        from gaac.config import DEFAULT_ENV
        from gaac.presets import make_preset, preset_for_env

        parse_only(RunArgs, rest, default=RunArgs(make_preset(preset_for_env(DEFAULT_ENV))))
        return
    code = main(["run", *rest, "--dry-run"])
    out = capsys.readouterr()
    assert code == 0, f"{cmd}: exit code {code}\n{(out.out + out.err)[-3000:]}"
    assert "env steps" in out.out  # the dry run's last line: the steps the run would take


@functools.cache
def gaac_help(command: str) -> str:
    from gaac.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        code = main([command, "--help"] if command else ["--help"])
    assert code == 0, f"gaac {command} --help exited {code}"
    return buf.getvalue()


def check_synopsis(cmd: Command, argv: list[str]) -> None:
    from gaac.cli import COMMANDS as CLI_COMMANDS

    if argv[0] != "gaac":  # an inline python benchmarks/X.py span
        check_python(cmd, argv)
        return
    if len(argv) > 1 and argv[1].isupper():  # gaac COMMAND, a placeholder
        return
    command = argv[1] if len(argv) > 1 and not argv[1].startswith("-") else ""
    assert not command or command in CLI_COMMANDS, f"{cmd}: no command {command!r}"
    if command == "":
        flags = {f for f in FLAG.findall(cmd.text)}
        assert flags <= {"--version", "--help", "--debug"}, f"{cmd}: unknown {flags}"
        return
    known = set(FLAG.findall(gaac_help(command)))
    unknown = sorted(set(FLAG.findall(" ".join(argv[2:]))) - known)
    assert not unknown, f"{cmd}: not flags of gaac {command}: {unknown}"


# ------------------------------------------------------------------------- other commands


def _script_of(words: list[str]) -> str | None:
    return next((w for w in words if w.startswith("benchmarks/") and w.endswith(".py")), None)


def has_parser(script: str) -> bool:
    """Whether a script reads flags (``--help`` of one that does not would run it)."""
    path = ROOT / script
    return path.is_file() and bool(re.search(r"argparse|base_parser|tyro", path.read_text()))


@functools.cache
def benchmark_helps() -> dict[str, str]:
    """``--help`` of every benchmark script a page uses with flags, from one helper process."""
    scripts = {
        s
        for c in COMMANDS
        if (s := _script_of(argv_of(c))) and FLAG.search(c.text) and has_parser(s)
    }
    if (ROOT / RUNNER).is_file():
        scripts.add(RUNNER)
    return benchmark_helps_of(tuple(sorted(scripts)))


@functools.cache
def benchmark_helps_of(scripts: tuple[str, ...]) -> dict[str, str]:
    """``--help`` of the given benchmark scripts, from one helper process."""
    helper = (
        "import contextlib, io, json, os, runpy, sys\n"
        "out = {}\n"
        "for path in sys.argv[1:]:\n"
        "    buf = io.StringIO()\n"
        "    sys.path.insert(0, os.path.dirname(os.path.abspath(path)))\n"
        "    sys.argv = [path, '--help']\n"
        "    try:\n"
        "        with contextlib.redirect_stdout(buf):\n"
        "            runpy.run_path(path, run_name='__main__')\n"
        "    except SystemExit:\n"
        "        pass\n"
        "    out[path] = buf.getvalue()\n"
        "print(json.dumps(out))\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "120"}
    res = subprocess.run(
        [sys.executable, "-c", helper, *scripts],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def check_python(cmd: Command, argv: list[str]) -> None:
    if argv[1:3] == ["-m", "pytest"]:
        files = [a.split("::")[0] for a in argv[3:] if not a.startswith("-")]
        missing = [f for f in files if not (ROOT / f).exists()]
        assert files and not missing, f"{cmd}: missing test files {missing}"
        return
    if argv[1:3] == ["-m", "pip"]:
        check_pip(cmd, argv[2:])
        return
    script = argv[1] if len(argv) > 1 else ""
    assert script.startswith("benchmarks/") and script.endswith(".py"), (
        f"{cmd}: no rule for this python command (tests/test_docs.py)"
    )
    if Path(script).stem.isupper():  # benchmarks/X.py, a placeholder on a page about the rules
        return
    assert (ROOT / script).is_file(), f"{cmd}: {script} does not exist"
    flags = set(FLAG.findall(" ".join(argv[2:])))
    if flags:
        assert has_parser(script), f"{cmd}: {script} takes no flags (it has no argument parser)"
        known = set(FLAG.findall(benchmark_helps()[script]))
        assert flags <= known, f"{cmd}: not flags of {script}: {sorted(flags - known)}"
    if script == RUNNER:
        words = [w for w in argv[2:] if not w.startswith("-")]
        assert words and (words[0] in runner_studies() or words[0].isupper()), (
            f"{cmd}: {words[:1]} is not a study of {RUNNER} ({sorted(runner_studies())})"
        )


@functools.cache
def runner_studies() -> set[str]:
    """The studies of ``benchmarks/run.py``, read off the choices in its ``--help`` usage line."""
    assert (ROOT / RUNNER).is_file(), f"{RUNNER} does not exist"
    found = re.search(r"usage:.*?\{([\w,\s-]+)\}", benchmark_helps()[RUNNER], re.S)
    assert found, f"{RUNNER} --help names no studies"
    return {w for w in re.sub(r"\s", "", found.group(1)).split(",") if w}


@functools.cache
def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z0-9_.-]+)\s*:(?!=)", text, re.M))


@functools.cache
def extras() -> set[str]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return set(data["project"].get("optional-dependencies", {}))


def check_pip(cmd: Command, argv: list[str]) -> None:
    assert argv[1:2] == ["install"], f"{cmd}: only 'pip install' has a rule"
    targets = [a for a in argv[2:] if not a.startswith("-")]
    named = [
        e.strip() for t in targets for m in re.findall(r"\[([^\]]*)\]", t) for e in m.split(",")
    ]
    assert targets and all(t.startswith((".", "gaac")) for t in targets), (
        f"{cmd}: installs something other than this package"
    )
    assert set(named) <= extras(), f"{cmd}: unknown extras {sorted(set(named) - extras())}"


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: f"{c.page}:{c.line}")
def test_command(cmd: Command, capsys):
    argv = argv_of(cmd)
    assert argv, f"{cmd}: empty"
    if cmd.kind == "synopsis":
        check_synopsis(cmd, argv)
    elif argv[0] == "gaac":
        check_gaac(cmd, argv, capsys)
    elif argv[0] in ("python", "python3"):
        check_python(cmd, argv)
    elif argv[0] == "make":
        missing = [t for t in argv[1:] if not t.startswith("-") and t not in make_targets()]
        assert len(argv) > 1 and not missing, f"{cmd}: no Makefile target {missing}"
    elif argv[0] in ("pip", "pip3"):
        check_pip(cmd, argv)
    else:
        pytest.fail(
            f"{cmd}: no rule for {argv[0]!r} (add one to tests/test_docs.py or tag the block 'text')"
        )


def test_the_pages_hold_commands_of_every_kind():
    kinds = {argv_of(c)[0] for c in COMMANDS if c.kind == "shell"}
    assert {"gaac", "python", "make"} <= kinds
    runs = [c for c in COMMANDS if c.kind == "shell" and argv_of(c)[:2] == ["gaac", "run"]]
    assert len(runs) >= 10


# -------------------------------------------------------------- removed code, at a commit

GIT_SHOW = re.compile(r"git show ([0-9a-f]{7,40}):([^`\s]*)")


def historic_lines(page: Path) -> dict[int, str]:
    """Line -> commit, for every paragraph (with the table that follows it) naming
    ``git show REV:PATH``: what it says about paths and flags holds at REV."""
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), page.read_text(encoding="utf-8"))
    blocks: list[list[tuple[int, str]]] = [[]]
    for no, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            blocks.append([])
        elif line.lstrip().startswith("|") and not blocks[-1] and len(blocks) > 1:
            blocks.pop()  # a table belongs to the paragraph before it
            blocks[-1].append((no, line))
        else:
            blocks[-1].append((no, line))
    out: dict[int, str] = {}
    for block in blocks:
        revs = {m.group(1) for _, ln in block for m in GIT_SHOW.finditer(ln)}
        if revs:
            out.update({no: sorted(revs)[0] for no, _ in block})
    return out


def git(*args: str) -> subprocess.CompletedProcess:
    res = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, timeout=60)
    if res.returncode != 0 and b"not a git repository" in res.stderr:
        pytest.skip("not a git checkout")
    return res


@functools.cache
def exists_at(rev: str, path: str) -> bool:
    return git("cat-file", "-e", f"{rev}:{path.rstrip('/')}").returncode == 0


@functools.cache
def config_fields_at(rev: str) -> frozenset[str]:
    """The field names of the config dataclasses at a commit (a flag's last part, underscored)."""
    res = git("show", f"{rev}:src/gaac/config.py")
    assert res.returncode == 0, f"no src/gaac/config.py at {rev}"
    return frozenset(re.findall(r"^\s+(\w+): ", res.stdout.decode(), re.M))


def existed_at(rev: str, flag: str, family: bool) -> bool:
    last = flag.removeprefix("--").split(".")[-1].replace("-", "_").removeprefix("no_")
    fields = config_fields_at(rev)
    return any(f.startswith(last) for f in fields) if family else last in fields


def test_git_show_spans_resolve():
    """`git show REV:PATH` on a page names a file (or folder) that exists at REV."""
    bad, seen = [], 0
    for page in PAGES:
        for line, span, _ in inline_code(page):
            for m in GIT_SHOW.finditer(span):
                path = m.group(2)
                if not path or path.rstrip("/").split("/")[-1].isupper() or "…" in path:
                    continue
                seen += 1
                if not exists_at(m.group(1), path):
                    bad.append(f"{rel(page)}:{line}: `{span}`: no {path} at {m.group(1)}")
    assert seen and not bad, "\n".join(bad)


def test_every_deleted_benchmark_script_has_its_paragraph():
    """Each benchmark script deleted since a commit the pages cite is named on some page as
    `git show REV:benchmarks/X.py`, beside what it measured."""
    named: dict[str, set[str]] = {}
    for page in PAGES:
        for _, span, _ in inline_code(page):
            for m in GIT_SHOW.finditer(span):
                named.setdefault(m.group(1), set()).add(m.group(2))
    missing = []
    for rev, paths in named.items():
        res = git("ls-tree", "--name-only", rev, "benchmarks/")
        old = [p for p in res.stdout.decode().split() if p.endswith(".py")]
        missing += [f"{rev}:{p}" for p in old if not (ROOT / p).exists() and p not in paths]
    assert named and not missing, f"deleted scripts no page names: {missing}"


# ------------------------------------------------------------------------ python, names


def test_python_blocks_compile_and_import():
    blocks = [(p, s, b) for p in PAGES for tag, s, b in fenced_blocks(p) if tag == "python"]
    assert blocks
    for page, start, body in blocks:
        tree = ast.parse(body, filename=f"{rel(page)}:{start}")
        imports = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
        exec(compile(ast.Module(imports, type_ignores=[]), rel(page), "exec"), {})


def resolve(name: str) -> object:
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(name)


def test_named_modules_and_files_exist():
    bad = []
    for page in PAGES:
        historic = historic_lines(page)
        for line, span, after in inline_code(page):
            where = f"{rel(page)}:{line}: `{span}`"
            if re.fullmatch(r"gaac(\.\w+)+", span) and not after.lstrip().startswith("→"):
                try:
                    resolve(span)
                except (ImportError, AttributeError) as exc:
                    bad.append(f"{where}: {exc}")
            if re.fullmatch(r"(benchmarks|tests|src|docs)/[\w./-]+", span):
                if any(part.isupper() for part in re.split(r"[/.]", span)):
                    continue  # benchmarks/results/STUDY.md: a placeholder
                if line in historic:
                    if not exists_at(historic[line], span):
                        bad.append(f"{where}: no such file at {historic[line]}")
                elif not (ROOT / span).exists():
                    bad.append(f"{where}: no such file")
    assert not bad, "\n".join(bad)


# ----------------------------------------------------------------------- links, the page


def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"`|\*\*|\*", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return {slug(m) for m in re.findall(r"^#{1,6}\s+(.*?)\s*#*\s*$", text, re.M)}


def test_every_relative_link_resolves():
    bad, seen = [], 0
    for page in PAGES:
        text = FENCE.sub("", page.read_text(encoding="utf-8"))
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            seen += 1
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            if not dest.is_relative_to(ROOT) or not dest.exists():
                bad.append(f"{rel(page)}: {target} does not resolve inside the repository")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                bad.append(f"{rel(page)}: {target}: no heading #{anchor}")
    assert seen >= 5 and not bad, "\n".join(bad)


def test_readme_is_a_short_page_for_a_new_user():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md: {len(lines)} lines"
    assert len(text.split()) <= README_MAX_WORDS, f"README.md: {len(text.split())} words"
    wide = [i for i, ln in enumerate(lines, 1) if len(ln) > README_MAX_WIDTH]
    assert not wide, f"README.md: lines over {README_MAX_WIDTH} characters: {wide}"
    assert "## Use it on your own task\n" in text and "`make run`" in text and "`make test`" in text
    for name in ("method", "experiments", "options", "reproducibility"):
        assert f"(docs/{name}.md)" in text
    assert "(CHANGELOG.md)" in text


def test_the_readme_own_task_trains_with_one_command_and_acts_in_two_lines(tmp_path, monkeypatch):
    """README "Use it on your own task": its first command trains the example's Dict-observation
    env (here on the smoke preset's budget), and its Python block loads the policy and acts on
    a raw observation of that env."""
    import gymnasium as gym

    from gaac.cli import main
    from gaac.envs import resolve

    page = ROOT / "README.md"
    text = page.read_text(encoding="utf-8")
    head = text.index("## Use it on your own task\n")
    first, last = text.count("\n", 0, head), text.count("\n", 0, text.index("\n## ", head))
    blocks = [(t, b) for t, start, b in fenced_blocks(page) if first < start < last]
    shell = next(b for t, b in blocks if t == "bash").splitlines()[0]
    python = next(b for t, b in blocks if t == "python")
    argv = shlex.split(shell)
    out_at = argv.index("--out") + 1
    folder, argv[out_at] = argv[out_at], str(tmp_path / "own")
    monkeypatch.chdir(ROOT)
    assert main([*argv[1:], "--preset", "smoke", "--quiet"]) == 0
    env = gym.make(resolve(argv[argv.index("--env") + 1]))
    obs, _ = env.reset(seed=0)
    space = {"obs": obs}
    exec(python.replace(repr(folder).replace("'", '"'), repr(str(tmp_path / "own"))), space)
    assert isinstance(obs, dict) and env.action_space.contains(space["action"])


def test_every_page_stays_readable_in_one_sitting():
    long = [
        f"{rel(p)}: {n} lines"
        for p in PAGES
        if p.name != "README.md" or p.parent != ROOT
        if (n := len(p.read_text(encoding="utf-8").splitlines()))
        > (STUDY_PAGE_MAX_LINES if p.parent.name == "studies" else PAGE_MAX_LINES)
    ]
    assert not long, "\n".join(long)


UNPAGED_STUDIES = {"smoke"}  # the runner's own end-to-end check on tiny budgets


def test_every_study_has_its_page_and_each_page_its_study():
    pages = {p.stem: p for p in (ROOT / "docs" / "studies").glob("*.md")}
    assert set(pages) == runner_studies() - UNPAGED_STUDIES
    index = (ROOT / "docs" / "experiments.md").read_text(encoding="utf-8")
    for name, page in pages.items():
        text = page.read_text(encoding="utf-8")
        assert f"](studies/{name}.md)" in index, f"docs/experiments.md does not link {name}"
        assert f"](../../benchmarks/results/{name}.md)" in text, f"{rel(page)}: no results link"
        assert f"python benchmarks/run.py {name}" in text, f"{rel(page)}: no runner command"


def repo_files() -> list[Path]:
    res = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        timeout=60,
    )
    if res.returncode != 0:
        pytest.skip("not a git checkout: no list of the repository's files")
    return [ROOT / n for n in res.stdout.decode().split("\0") if n and (ROOT / n).is_file()]


def test_no_file_refers_to_a_path_outside_the_repository():
    outside = [b".." + b"/shared", b"/work/" + b"shared"]  # spelled apart: this file holds them
    bad = [
        rel(p)
        for p in repo_files()
        if p.stat().st_size < 50_000_000 and any(o in p.read_bytes() for o in outside)
    ]
    assert not bad, f"these files refer to a folder outside the repository: {bad}"


def test_inline_code_stays_on_one_line():
    """An inline span broken over two lines would hide it from the checks above."""
    bad = []
    for page in PAGES:
        text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), page.read_text(encoding="utf-8"))
        bad += [
            f"{rel(page)}:{i}" for i, ln in enumerate(text.splitlines(), 1) if ln.count("`") % 2
        ]
    assert not bad, f"a backtick span crosses a line end at {bad}"


def test_every_fenced_block_says_what_it_holds():
    """An untagged block would escape the rules; these tags are the ones they know."""
    known = SHELL_TAGS | {"text", "python", "yaml", "json"}
    bad = [
        f"{rel(p)}:{start}: ```{tag}"
        for p in PAGES
        for tag, start, _ in fenced_blocks(p)
        if tag not in known
    ]
    assert not bad, f"tag these blocks with one of {sorted(known)}: {bad}"


def test_every_flag_named_in_inline_code_exists():
    """Inline `--name ...` spans (the options table, the method's choices) name real flags of
    some gaac command or benchmark script; `--model.*` names a family that must exist."""
    from gaac.cli import COMMANDS as CLI_COMMANDS

    known = {f for c in ("", *CLI_COMMANDS) for f in FLAG.findall(gaac_help(c))}
    known |= {f for text in benchmark_helps().values() for f in FLAG.findall(text)}
    bad = []
    for page in PAGES:
        historic = historic_lines(page)
        for line, span, _ in inline_code(page):
            if not span.startswith("--") or span in ("--flag", "--flags"):
                continue
            for flag in FLAG.findall(span):
                family = span[span.index(flag) + len(flag) :].startswith("*")
                ok = any(k.startswith(flag) for k in known) if family else flag in known
                if not ok and line in historic:  # a removed option, named where its code was
                    ok = existed_at(historic[line], flag, family)
                if not ok:
                    bad.append(f"{rel(page)}:{line}: {flag}")
    assert not bad, "\n".join(bad)
