"""README.md and the docs run as written: every shell and Python block, verbatim, in order, from a
fresh copy of the repository, and each does what the text says.

Marking convention (also in docs/CONVENTIONS.md)
------------------------------------------------
* A fenced block whose info string is ``bash`` or ``sh`` is run command by command with bash
  (a line is a command; ``#`` starts a comment); one whose info string is ``python`` is run as
  one script. Other blocks (```` ```text ````, plain ```` ``` ````) are never run: use them for
  usage synopses with ``[OPTIONS]`` and for output.
* An HTML comment on the line right before the fence marks the block:

  - ``<!-- readme-test: slow -->``: a long command (the full reproduction). The slow test runs
    it, in a fresh copy of its own; the ordered run skips it.
  - ``<!-- readme-test: skip: REASON -->``: not run (benchmarks that take minutes, a command
    that needs a cluster, the default campaign grid when the README also shows a shortened
    form that runs). Still checked: every ``armcosim`` command is parsed by armcosim's
    own parser (the subcommand and options must exist), every ``python SCRIPT`` names a script
    that exists and answers ``--help``.

  Other comments (``<!-- casadi-example -->``) are ignored.
* Two commands cannot run verbatim inside a test: ``pip install ...`` would point this
  environment's editable install at the copy, so it runs as ``pip install --dry-run --no-deps
  ...`` (the package must still build); the whole suite, ``python -m pytest`` with no path or
  plugin argument, would run this test again, so it runs with ``--collect-only``.

The files run, in this order: README.md, docs/*.md (alphabetical), cosim/README.md.

What "does what the text says" means here
-----------------------------------------
Every command exits 0, and then, by command (:func:`_check`): ``run --out F`` wrote a results
file with ``time`` and ``<component>.<variable>`` columns; ``--plot`` drew a figure that is not
blank where the rule says; ``export`` an SSP archive with its FMUs; ``build`` the FMUs it names;
``validate`` said ok; ``reproduce`` a report with every figure and the paper's claims;
``campaign`` a summary that states its computed run count; ``evaluate`` the metrics;
``check-block`` PASS lines; ``scenarios`` every shipped scenario; ``where`` the build root in the
copy; ``train``/``fit-fdi`` the parameter set; ``pythonfmu build`` the FMU. After all blocks,
``git status --porcelain`` of the copy is empty: the commands leave the clone clean. No number a
command prints is asserted (numbers change with the models); after the full reproduction the
README's claim table must say yes/no exactly as the report does (and tests/test_campaign.py
holds the README's campaign count to the one the grid computes).
"""
from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "cosim" / "README.md"]
MARK = re.compile(r"<!--\s*readme-test:\s*(slow|skip)\b:?\s*(.*?)\s*-->")
FENCE = re.compile(r"^\s*```(\w*)\s*$")
TIMEOUT = 1200


@dataclass
class Block:
    """One fenced block of a document."""

    doc: Path
    line: int
    lang: str
    code: str
    mark: str = ""          # "", "slow" or "skip"
    reason: str = ""

    @property
    def where(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"

    @property
    def runnable(self) -> bool:
        return self.lang in ("bash", "sh", "python")


def blocks(doc: Path) -> list[Block]:
    """The fenced blocks of ``doc`` with their marks."""
    out, lines = [], doc.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang, body = i, m.group(1), []
        i += 1
        while i < len(lines) and not FENCE.match(lines[i]):
            body.append(lines[i])
            i += 1
        prev = next((lines[k] for k in range(start - 1, -1, -1) if lines[k].strip()), "")
        mark = MARK.search(prev)
        out.append(Block(doc, start + 1, lang, "\n".join(body) + "\n", mark.group(1) if mark else "",
                         mark.group(2) if mark else ""))
        i += 1
    return out


def commands(code: str) -> list[str]:
    """The commands of a shell block: one per line (``\\`` continues a line), comments dropped."""
    out, pending = [], ""
    for raw in code.splitlines():
        line = pending + raw
        if line.rstrip().endswith("\\"):
            pending = line.rstrip()[:-1] + " "
            continue
        pending = ""
        if line.strip() and not line.strip().startswith("#"):
            out.append(line.strip())
    return out


def substitute(command: str) -> str:
    """The two commands a test cannot run verbatim (see the module docstring)."""
    parts = []
    for seg in command.split("&&"):
        argv = shlex.split(seg, comments=True)
        if argv[:2] == ["pip", "install"]:
            seg = seg.replace("pip install", "pip install --dry-run --no-deps", 1)
        elif argv[:1] in (["python"], ["python3"]) and argv[1:3] == ["-m", "pytest"] \
                and all(a.startswith("-") and not a.startswith("--armcosim") for a in argv[3:]):
            seg = seg.rstrip() + " --collect-only"
        parts.append(seg)
    return "&&".join(parts)


# ---------------------------------------------------------------- the fresh copy
def fresh_copy(dest: Path) -> Path:
    """Every tracked file of this checkout (as it is in the working tree) in a new git repository."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    git = ["git", "-c", "user.name=readme-test", "-c", "user.email=readme-test@localhost"]
    subprocess.run(git + ["init", "-q"], cwd=dest, check=True)
    subprocess.run(git + ["add", "-A"], cwd=dest, check=True)
    subprocess.run(git + ["commit", "-qm", "fresh copy"], cwd=dest, check=True)
    return dest


def environment(tmp: Path) -> dict:
    env = dict(os.environ)
    for name in ("ARMCOSIM_BUILD", "ARMCOSIM_NO_ENSURE", "PYTEST_ADDOPTS"):
        env.pop(name, None)
    # (the documents' own snippets run tools that leave files in TMPDIR: Ecos keeps every archive
    # it unpacked there)
    (tmp / "tmp").mkdir(exist_ok=True)
    env.update(XDG_DATA_HOME=str(tmp / "user-data"), MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1", COLUMNS="120",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}", TMPDIR=str(tmp / "tmp"))
    return env


@contextlib.contextmanager
def inside(path: Path):
    before = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(before)


# ---------------------------------------------------------------- running and checking
def run_block(block: Block, copy: Path, env: dict) -> None:
    print(f"--- {block.where} ({block.lang})", flush=True)     # shown when the test fails
    if block.lang == "python":
        p = subprocess.run([sys.executable, "-c", block.code], cwd=copy, env=env, capture_output=True, text=True,
                           timeout=TIMEOUT)
        assert p.returncode == 0, f"{block.where}: the Python block failed:\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
        return
    for command in commands(block.code):
        print(f"$ {substitute(command)}", flush=True)
        p = subprocess.run(["bash", "-c", substitute(command)], cwd=copy, env=env,
                           capture_output=True, text=True, timeout=TIMEOUT)
        assert p.returncode == 0, f"{block.where}: `{command}` exited {p.returncode}:\n{p.stdout[-2000:]}\n" \
                                  f"{p.stderr[-3000:]}"
        for seg in command.split("&&"):
            _check(_argv(seg), p.stdout + p.stderr, copy, f"{block.where}: `{seg.strip()}`")


def _argv(segment: str) -> list[str]:
    """The words of one command, up to a pipe (``armcosim evaluate r.csv | head``: the armcosim part)."""
    argv = shlex.split(segment, comments=True)
    return argv[:argv.index("|")] if "|" in argv else argv


def _parse(argv, copy):
    from cosim.cli import build_parser
    with inside(copy):                   # defaults that depend on where the command runs
        return build_parser().parse_args(argv)


def _image_ok(path: Path, what: str) -> None:
    from PIL import Image
    assert path.is_file(), f"{what}: no figure at {path}"
    with Image.open(path) as im:
        colors = im.convert("L").getcolors(maxcolors=1 << 16)
        assert im.size[0] >= 400 and colors is not None and len(colors) > 20, f"{what}: {path} looks blank"


def _check(argv, output: str, copy: Path, what: str) -> None:
    """What the command must have done (see the module docstring)."""
    if argv[:2] == ["pythonfmu", "build"]:
        script, dest = argv[argv.index("-f") + 1], argv[argv.index("-d") + 1]
        assert (copy / dest / f"{Path(script).stem}.fmu").is_file(), f"{what}: no FMU made"
        return
    if not argv or argv[0] != "armcosim":
        return
    args = _parse(argv[1:], copy)
    at = lambda p: copy / p if not Path(p).is_absolute() else Path(p)  # noqa: E731
    if args.command == "run":
        if args.out:
            import cosim
            res = cosim.read_results(at(args.out))
            assert len(res) > 0 and all(re.fullmatch(r"[A-Za-z_]\w*\.\S+", c) for c in res.columns), what
        if args.plot:
            target = at(args.plot_out) if args.plot_out else copy / "results" / "plots" / f"{Path(args.system).stem}.png"
            _image_ok(target, what)
    elif args.command == "export":
        with zipfile.ZipFile(at(args.out)) as z:
            names = z.namelist()
        assert "SystemStructure.ssd" in names and any(n.startswith("resources/") and n.endswith(".fmu")
                                                      for n in names), what
    elif args.command == "build":
        from models.registry import block_names
        out = at(args.out) if args.out else copy / "build" / "fmus"
        for name in args.blocks or block_names():
            assert (out / f"{name}.fmu").is_file(), f"{what}: no {name}.fmu in {out}"
    elif args.command == "validate":
        assert output.count(": ok") >= 1 and "error" not in output.lower(), what
    elif args.command == "reproduce":
        from workflows.figures import FIGURES
        out = at(args.out)
        report = (out / "report.md").read_text()
        assert "### The paper's claims about its controllers" in report, what
        for name in FIGURES:
            if name == "fig03_rls.png" and args.no_train:
                continue
            _image_ok(out / name, what)
    elif args.command == "campaign":
        out = at(args.out)
        assert (out / "summary.md").is_file() and (out / "campaign.parquet").is_file(), what
        assert re.search(r"= \d+ runs", output), what
    elif args.command == "evaluate":
        assert ("detection" in output.lower()) or output.lstrip().startswith("{"), what
    elif args.command == "check-block":
        assert "PASS" in output, what
    elif args.command == "scenarios":
        import cosim
        listed = {line.split()[0] for line in output.splitlines() if line.strip()}
        assert set(cosim.scenarios()) <= listed, what
    elif args.command == "where":
        assert f"build root  {copy}" in output or f"build root  {copy.resolve()}" in output, what
    elif args.command == "train" and not args.sweep:
        assert at(args.out).is_file() if args.out else (copy / "build" / "params" / "nn_theta.ssv").is_file(), what
    elif args.command == "fit-fdi":
        for path in (args.out, args.model_out):
            if path:
                assert at(path).is_file(), what


def check_skipped(block: Block, copy: Path, env: dict) -> None:
    """A block marked skip: its armcosim commands parse, its scripts exist and answer --help."""
    assert block.reason, f"{block.where}: a skipped block must say why (<!-- readme-test: skip: REASON -->)"
    for command in commands(block.code) if block.lang in ("bash", "sh") else []:
        for seg in command.split("&&"):
            argv = _argv(seg)
            if argv and argv[0] == "armcosim":
                try:
                    _parse(argv[1:], copy)
                except SystemExit as exc:             # pragma: no cover - the failure message
                    pytest.fail(f"{block.where}: `{seg.strip()}` does not parse ({exc})")
            elif len(argv) > 1 and argv[0] in ("python", "python3") and argv[1].endswith(".py"):
                script = copy / argv[1]
                assert script.is_file(), f"{block.where}: no script {argv[1]}"
                p = subprocess.run([sys.executable, str(script), "--help"], cwd=copy, env=env, capture_output=True,
                                   text=True, timeout=300)
                assert p.returncode == 0, f"{block.where}: `{argv[1]} --help` failed:\n{p.stderr[-1500:]}"


def _all_blocks():
    return [b for doc in DOCS for b in blocks(doc)]


# ---------------------------------------------------------------- the tests
def test_the_docs_have_runnable_blocks_and_marks_with_reasons():
    found = _all_blocks()
    assert any(b.runnable and not b.mark for b in found if b.doc.name == "README.md")
    for b in found:
        if b.mark == "skip":
            assert b.reason, b.where
        if b.mark:
            assert b.runnable, f"{b.where}: a readme-test mark on a block that is never run"
    first = next(b for b in found if b.runnable)
    assert first.doc.name == "README.md" and "armcosim reproduce" in first.code and "python -m pytest -q" in first.code


def test_substitutions_only_touch_the_two_commands():
    assert substitute("pip install -e . && armcosim reproduce") == \
        "pip install --dry-run --no-deps -e . && armcosim reproduce"
    assert substitute("python -m pytest -q") == "python -m pytest -q --collect-only"
    kept = "python -m pytest -q --armcosim-block controller=x.fmu build/foreign"
    assert substitute(kept) == kept


def test_readme_and_docs_run_in_order_from_a_fresh_copy(tmp_path):
    copy = fresh_copy(tmp_path / "clone")
    env = environment(tmp_path)
    ran = 0
    for block in _all_blocks():
        if not block.runnable or block.mark == "slow":
            continue
        if block.mark == "skip":
            check_skipped(block, copy, env)
            continue
        run_block(block, copy, env)
        ran += 1
    assert ran >= 5
    status = subprocess.run(["git", "status", "--porcelain"], cwd=copy, capture_output=True, text=True).stdout
    assert status == "", f"the README's commands left files in the clone:\n{status}"
    assert not (tmp_path / "user-data").exists() or not any((tmp_path / "user-data").rglob("*.fmu")), \
        "inside the checkout nothing may go to the per-user directory"


@pytest.mark.slow
@pytest.mark.parametrize("block", [b for b in _all_blocks() if b.mark == "slow"], ids=lambda b: b.where)
def test_slow_blocks_run_from_a_fresh_copy(block, tmp_path):
    copy = fresh_copy(tmp_path / "clone")
    run_block(block, copy, environment(tmp_path))
    status = subprocess.run(["git", "status", "--porcelain"], cwd=copy, capture_output=True, text=True).stdout
    assert status == "", f"{block.where} left files in the clone:\n{status}"
    report = copy / "results" / "paper" / "report.md"
    if "armcosim reproduce" in block.code and report.is_file():
        _readme_claims_match_the_report(report.read_text())


def _claim_rows(text: str) -> dict:
    """``claim text -> (holds on the RMS, holds on the final sample)`` of a claims table."""
    from workflows.paper_table import CLAIMS
    rows = {}
    for claim in CLAIMS:
        m = re.search(rf"^\| {re.escape(claim.text)} \| (\**\w+\**)[:|].*?\| (\**\w+\**)[:|]", text, re.M)
        if m:
            rows[claim.text] = tuple(v.strip("*").lower() for v in m.groups())
    return rows


def _readme_claims_match_the_report(report: str) -> None:
    readme = _claim_rows((ROOT / "README.md").read_text())
    measured = _claim_rows(report.split("### Sensitivity")[0])
    assert readme and readme == measured, f"README claims {readme}\nreport says {measured}"
