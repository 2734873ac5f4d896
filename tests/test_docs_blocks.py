"""The interface reference (docs/blocks.md) is current and complete, and the repository is self-contained.

- docs/blocks.md equals what ``python tools/gen_blocks_doc.py`` generates now from the variable
  tables, the scenario files and the slot contracts (a changed block, scenario or contract
  without a regenerated reference fails here, with the command that fixes it);
- every variable of every block, every scenario and every slot port appears in it;
- no tracked file points outside the repository (a clone holds only what is tracked);
- every relative link in the README and docs/ names a file that exists.
"""
from __future__ import annotations

import re
import runpy
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS_MD = ROOT / "docs" / "blocks.md"

#: Text that points outside the repository (the spec a clone does not have).
OUTSIDE = re.compile(r"\.\./shared|shared/spec|/work/|SYSTEM\.md|FIELD-NOTES|DESIGN\.md")
#: Files another branch owns while this check lands; the lead drops each entry when merging
#: that branch (and the test below fails once an entry is no longer needed).
PENDING = {}


@pytest.fixture(scope="module")
def generator():
    return runpy.run_path(str(ROOT / "tools" / "gen_blocks_doc.py"), run_name="gen_blocks_doc")


@pytest.fixture(scope="module")
def generated(generator):
    return generator["render"]()


def test_docs_blocks_md_is_current(generated):
    committed = BLOCKS_MD.read_text()
    if committed != generated:
        import difflib
        diff = "\n".join(list(difflib.unified_diff(committed.splitlines(), generated.splitlines(), "committed",
                                                   "generated", n=0, lineterm=""))[:20])
        pytest.fail(f"docs/blocks.md is stale: run `python tools/gen_blocks_doc.py`\n{diff}")


def test_the_check_command_says_current(tmp_path):
    p = subprocess.run(["python", str(ROOT / "tools" / "gen_blocks_doc.py"), "--check"], capture_output=True,
                       text=True, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    stale = tmp_path / "stale.md"
    stale.write_text("old\n")
    p = subprocess.run(["python", str(ROOT / "tools" / "gen_blocks_doc.py"), "--check", "--out", str(stale)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert p.returncode == 1 and "is stale; regenerate with `python tools/gen_blocks_doc.py`" in p.stdout


def test_every_block_variable_is_in_the_reference(generator, generated):
    from cosim.contracts import fold_names
    from fmu.variables import VariableTable
    from models.registry import block_names, make_block

    for name in block_names():
        block = make_block(name)
        assert f"### {name}\n" in generated
        section = generated.split(f"### {name}\n", 1)[1].split("\n### ", 1)[0]
        names = [r.name for r in VariableTable(block).rows]
        shown = {row["name"] for row in generator["variable_rows"](block)}
        for folded in shown:
            assert f"`{folded}`" in section, (name, folded)
        # every variable is either a row of its own or inside a folded row
        covered = set()
        for folded in shown:
            covered |= set(_expand(folded))
        assert set(names) <= covered, (name, sorted(set(names) - covered)[:5])
        assert len(fold_names(names)) >= 1


def _expand(folded: str) -> list[str]:
    """``V[1..2,1..3]`` -> its six names; a plain name -> itself."""
    import itertools
    out = []
    for part in folded.split(", "):
        m = re.fullmatch(r"(.*)\[(.*)\]", part)
        if not m or ".." not in m.group(2):
            out.append(part)
            continue
        ranges = []
        for dim in m.group(2).split(","):
            lo, _, hi = dim.partition("..")
            ranges.append(range(int(lo), int(hi or lo) + 1))
        out += [f"{m.group(1)}[{','.join(map(str, idx))}]" for idx in itertools.product(*ranges)]
    return out


def test_every_scenario_and_slot_port_is_in_the_reference(generated):
    import cosim
    from cosim.contracts import slots

    for name in cosim.scenarios():
        assert f"### scenario {name}\n" in generated
        for comp in cosim.describe(name).components:
            assert f"`{comp.source}`" in generated
    for name, slot in slots().items():
        section = generated.split(f"### slot {name}\n", 1)[1].split("\n### ", 1)[0]
        for port in slot.ports:
            assert f"`{port.name}`" in section, (name, port.name)
        for tol in slot.behaviour.tolerances:
            assert f"| {tol.name} |" in section, (name, tol.name)


def _tracked() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return [ROOT / f for f in out.stdout.splitlines()]


def test_no_file_points_outside_the_repository():
    bad = []
    for path in _tracked():
        rel = path.relative_to(ROOT).as_posix()
        if rel in PENDING or path == Path(__file__) or not path.is_file() or path.suffix in (".png", ".fmu", ".so"):
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                bad.append(f"{rel}:{i}: {line.strip()[:100]}")
    assert not bad, "point to docs/blocks.md (or docs/NOTES.md) instead:\n" + "\n".join(bad)


def test_pending_exemptions_are_still_needed():
    for rel, why in PENDING.items():
        path = ROOT / rel
        assert path.is_file() and OUTSIDE.search(path.read_text()), \
            f"{rel} ({why}) no longer points outside: drop it from PENDING"


def test_relative_links_in_the_docs_resolve():
    docs = [ROOT / "README.md", ROOT / "cosim" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for doc in docs:
        text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = (doc.parent / target.split("#", 1)[0]).resolve()
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: ({target})")
    assert not broken, broken
