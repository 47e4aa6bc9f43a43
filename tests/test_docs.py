"""The docs run as written: every fenced code block of the README and the tutorial is executed, in order, in
a temporary folder, with only the data the docs create themselves.

A block may be preceded by directives in an HTML comment (invisible on the page):

* ``<!-- docs-test: skip REASON -->``: not run (the main job and the test suite themselves; two programs
  that must run side by side);
* ``<!-- docs-test: replace "OLD" "NEW" -->``: run with OLD replaced by NEW (a shorter training than the
  page recommends, the same command otherwise).

``bash`` blocks run line by line: ``dualtrain …`` through the console script's entry point in this process
(:func:`dualtrain.cli.main`, what ``python -m dualtrain …`` runs: the same parser, the same exit status, without
a fresh interpreter's start per line) and ``python x.py`` with this interpreter in its own process (a path that
exists in the repository is taken from there); each must exit 0.  ``python`` blocks run in one namespace per
page.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "tutorial.md"]
_FENCE = re.compile(r"^```(\w*)\s*$")
_DIRECTIVE = re.compile(r"<!--\s*docs-test:\s*(.*?)\s*-->")


def blocks(path: Path) -> list[dict]:
    """The fenced blocks of a page: language, code, and the directives just before each."""
    out, lines, i, pending = [], path.read_text().splitlines(), 0, []
    while i < len(lines):
        m = _DIRECTIVE.search(lines[i])
        if m:
            pending.append(m.group(1))
        f = _FENCE.match(lines[i])
        if f:
            j = i + 1
            while not _FENCE.match(lines[j]):
                j += 1
            out.append({"lang": f.group(1) or "bash", "code": "\n".join(lines[i + 1 : j]), "directives": pending,
                        "line": i + 1})
            pending, i = [], j
        elif lines[i].strip() and not m:
            pending = []  # a directive applies to the block right after it
        i += 1
    return out


def _apply(code: str, directives: list[str]) -> str | None:
    for d in directives:
        if d.startswith("skip"):
            return None
        if d.startswith("replace"):
            old, new = shlex.split(d[len("replace"):])
            assert old in code, f"the directive replaces {old!r}, which the block does not contain"
            code = code.replace(old, new)
    return code


def _command(line: str) -> list[str]:
    argv = shlex.split(line, comments=True)
    if argv[0] == "dualtrain":
        return [sys.executable, "-m", "dualtrain", *argv[1:]]
    if argv[0] == "python":
        return [sys.executable, *(str(ROOT / a) if (ROOT / a).exists() else a for a in argv[1:])]
    raise AssertionError(f"the docs runner does not know how to run {line!r}")


def _main(argv: list[str]) -> int:
    """The console script on ``argv``: its return value, or the status of the ``SystemExit`` it raised."""
    from dualtrain.cli import main

    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_code_block_of_the_page_runs_as_written(page, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    ran = skipped = 0
    for b in blocks(page):
        code = _apply(b["code"], b["directives"])
        if code is None:
            skipped += 1
            continue
        if b["lang"] == "python":
            exec(compile(code, f"{page.name}:{b['line']}", "exec"), namespace)
        else:
            for line in code.splitlines():
                if line.strip() and not line.lstrip().startswith("#"):
                    argv = _command(line)
                    if argv[1:3] == ["-m", "dualtrain"]:
                        rc = _main(argv[3:])
                        out = capsys.readouterr()
                        assert rc == 0, f"{page.name}:{b['line']}: {line}\n{out.out[-2000:]}{out.err[-3000:]}"
                        continue
                    r = subprocess.run(argv, capture_output=True, text=True, timeout=300)
                    assert r.returncode == 0, f"{page.name}:{b['line']}: {line}\n{r.stdout[-2000:]}{r.stderr[-3000:]}"
        ran += 1
    assert ran >= 1 and skipped <= ran, (ran, skipped)  # the page's blocks were run, not skipped


def test_the_runner_reads_directives_and_blocks():
    page = ROOT / "docs" / "tutorial.md"
    bs = blocks(page)
    assert len(bs) >= 6 and any(d.startswith("replace") for b in bs for d in b["directives"])
    assert _apply("train --episodes 200", ['replace "--episodes 200" "--episodes 2"']) == "train --episodes 2"
    assert _apply("x", ["skip two programs"]) is None


# -- every output path the docs name is one a command writes ---------------------------------------------------
_OUTPUT = re.compile(r"(?<![\w/.-])((?:[\w.-]+/)+[\w*.-]+\.(?:safetensors|csv|json|md|png|html|npz))\b")
_OUT_FLAG = re.compile(r"dualtrain (\w+)\b[^\n`]*?--out ([\w./-]+)")
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "examples").glob("*.py"))]


def _out_folders() -> dict[str, set[str]]:
    """Every output folder the docs give a command (``dualtrain CMD … --out DIR``), and each command's default."""
    from shared_control.argtypes import DEFAULT_OUT

    folders: dict[str, set[str]] = {}
    for cmd, out in DEFAULT_OUT.items():
        folders.setdefault(out, set()).add(cmd)
    for f in DOC_FILES:
        for cmd, out in _OUT_FLAG.findall(f.read_text()):
            folders.setdefault(out.rstrip("/"), set()).add(cmd)
    return folders


def unwritten_paths(files=DOC_FILES) -> list[str]:
    """The paths in ``files`` that are neither in the repository nor written by a command into a folder the docs
    give it (or its default), nor relative to a command's output folder."""
    from shared_control.argtypes import COMMAND_OUTPUTS, writes

    folders, bad = _out_folders(), []
    for f in files:
        for path in _OUTPUT.findall(f.read_text()):
            if (ROOT / path).exists() or (f.parent / path).exists() or any(writes(c, path) for c in COMMAND_OUTPUTS):
                continue
            ok = any(path.startswith(d + "/") and any(writes(c, path[len(d) + 1:]) for c in cmds)
                     for d, cmds in folders.items())
            if not ok:
                bad.append(f"{f.name}: {path}")
    return bad


def test_every_output_path_in_the_docs_is_one_a_command_writes(tmp_path):
    assert unwritten_paths() == []
    # the check fails on what it must: a checkpoint reproduce never wrote, a summary train does not write
    page = tmp_path / "page.md"
    page.write_text("use results/I-1/agent.safetensors, out/agent/agent.safetensors and agent/summary.csv\n")
    assert [p.split(": ")[1] for p in unwritten_paths([page])] == ["results/I-1/agent.safetensors",
                                                                   "agent/summary.csv"]
