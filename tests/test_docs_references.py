"""Every reference in the docs and the code resolves inside the repository (issue 22 item 1).

Users install tenslab without the developers' ../shared folder, so no doc, source file or
benchmark may send them to PAPER.md, PLANT.md, DESIGN.md, FIRMWARE.md or shared/paper; a
`docs/NAME.md` must exist, a `docs/NAME.md "Section"` must be a heading of it, and an
equation `docs/paper.md eq N` must be one docs/paper.md numbers."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = sorted([ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("benchmarks/**/*.py"),
                  *(p for p in ROOT.glob("tenslab/**/*") if p.suffix in (".py", ".toml", ".md", ".csv"))])
OUTSIDE = re.compile(r"(?<![\w-])(?:PAPER|PLANT|DESIGN|FIRMWARE)\.md|\.\./shared\b|\bshared/paper\b|/work/shared")
DOC = re.compile(r"\bdocs/([\w.-]+?\.md)\b")
SECTION = re.compile(r'\bdocs/([\w.-]+?\.md),?\s+"([^"]+)"')
EQUATION = re.compile(r"\bdocs/paper\.md(?:'s)?\s+eqs?\s+([\d\s,\-and]+)")


def text_of(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def headings(name: str) -> set[str]:
    return {line.lstrip("#").strip() for line in text_of(ROOT / "docs" / name).splitlines() if line.startswith("#")}


def names_section(cited: str, name: str) -> bool:
    """A heading is cited by its whole text or by the part before its ":" or " (...)"."""
    return any(h == cited or h.startswith((cited + ":", cited + " (")) for h in headings(name))


def where(path: Path, text: str, start: int) -> str:
    return f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, start) + 1}"


def paper_equations() -> set[int]:
    return {int(n) for n in re.findall(r"\((\d+)\)\s*$", text_of(ROOT / "docs" / "paper.md"), re.M)}


def test_the_sources_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in SOURCES}
    assert {"README.md", "docs/paper.md", "tenslab/model.py", "tenslab/robots/data/six-rod.toml"} <= names
    assert len(SOURCES) > 100


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_reference_leaves_the_repository(path):
    text = text_of(path)
    bad = [f"{where(path, text, m.start())}: {m.group(0)}" for m in OUTSIDE.finditer(text)]
    assert not bad, "points outside the repository (write it into docs/, e.g. docs/paper.md): " + "; ".join(bad)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_docs_and_sections_named_exist(path):
    text = text_of(path)
    missing = [f"{where(path, text, m.start())}: docs/{m.group(1)}" for m in DOC.finditer(text)
               if not (ROOT / "docs" / m.group(1)).is_file()]
    assert not missing, "no such doc: " + "; ".join(missing)
    sections = [f"{where(path, text, m.start())}: docs/{m.group(1)} \"{' '.join(m.group(2).split())}\""
                for m in SECTION.finditer(text)
                if not names_section(" ".join(m.group(2).split()), m.group(1))]
    assert not sections, "no such section: " + "; ".join(sections)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_equations_cited_are_numbered_in_docs_paper(path):
    text = text_of(path)
    known = paper_equations()
    bad = []
    for m in EQUATION.finditer(text):
        for a, b in re.findall(r"(\d+)(?:\s*-\s*(\d+))?", m.group(1)):
            cited = set(range(int(a), int(b or a) + 1))
            if cited - known:
                bad.append(f"{where(path, text, m.start())}: eq {a}{'-' + b if b else ''}")
    assert not bad, f"docs/paper.md numbers equations {sorted(known)}; cited: " + "; ".join(bad)


def test_docs_paper_carries_the_equations_and_figures_the_code_cites():
    assert paper_equations() == set(range(3, 16))
    text = text_of(ROOT / "docs" / "paper.md")
    assert {"The robots", "Node numberings", "Steps", "The heuristic", "Greedy search", "Multi-generation Monte Carlo",
            "Validation on hardware (Table 3)", "Form-finding: dynamic relaxation with kinetic damping"} <= headings(
        "paper.md")
    for fact in ("1193 N/m", "770.6 N/m", "65 cm", "45 cm", "20 .. 30 cm", "8 .. 16 cm", "2.7 kg", "1.8 kg", "5.25 %"):
        assert fact in text, fact


def test_the_checks_catch_what_they_name(tmp_path):
    """The patterns above find each kind of bad reference (a check that finds nothing proves nothing)."""
    sample = ('see ../shared/PAPER.md and PLANT.md, shared/paper/table1.csv; docs/paper.md eq 9; '
              'docs/nowhere.md; docs/paper.md "No such heading"; docs/paper.md eqs 3-16')
    assert [m.group(0) for m in OUTSIDE.finditer(sample)] == ["../shared", "PAPER.md", "PLANT.md", "shared/paper"]
    assert "nowhere.md" in [m.group(1) for m in DOC.finditer(sample)]
    assert [m.group(2) for m in SECTION.finditer(sample)] == ["No such heading"]
    assert not names_section("No such heading", "paper.md") and names_section("Steps", "paper.md")
    assert [m.group(1).strip() for m in EQUATION.finditer(sample)] == ["9", "3-16"]


def test_drivers_md_lists_every_simulator_option():
    """docs/drivers.md's table of `sim://ROBOT?key=value` options names every SimConfig field (issue 22 item 15)."""
    import dataclasses

    from tenslab.sim.config import SimConfig
    text = text_of(ROOT / "docs" / "drivers.md")
    table = text[text.index("### Options (`sim://ROBOT?key=value"):]
    table = table[:table.index("\n###")]
    documented = {name for row in re.findall(r"^\| ([^|]+) \|", table, re.M) for name in re.findall(r"`(\w+)`", row)}
    assert {f.name for f in dataclasses.fields(SimConfig)} <= documented


BENCHMARK = re.compile(r"\bbenchmarks/([\w-]+\.py)\b")
DATE = re.compile(r"\|\s*(\d{4})-(\d{2})-(\d{2})\s*\|\s*$")


def benchmark_rows() -> dict[str, list[str]]:
    """script -> the docs/benchmarks.md table rows that name it."""
    rows = [line for line in text_of(ROOT / "docs" / "benchmarks.md").splitlines() if line.startswith("| ")]
    out: dict[str, list[str]] = {}
    for row in rows:
        for name in set(BENCHMARK.findall(row)):
            out.setdefault(name, []).append(row)
    return out


def test_every_benchmark_a_doc_cites_exists_and_says_when_it_measured():
    """Issue 22 item 2: a figure from a benchmark says which script made it, and docs/benchmarks.md
    when; a script cited in a doc but missing from the table (or without a date) fails here."""
    rows = benchmark_rows()
    cited = {}
    for path in [ROOT / "README.md", *ROOT.glob("docs/*.md")]:
        text = text_of(path)
        for m in BENCHMARK.finditer(text) if path.name != "benchmarks.md" else ():  # (the table itself)
            cited.setdefault(m.group(1), where(path, text, m.start()))
    assert {"sweep.py", "plant.py", "issue13.py"} <= set(cited)  # the search finds citations at all
    missing = [f"{at}: benchmarks/{name}" for name, at in cited.items() if not (ROOT / "benchmarks" / name).is_file()]
    assert not missing, "cited but not in benchmarks/: " + "; ".join(missing)
    unlisted = [f"{at}: benchmarks/{name}" for name, at in cited.items()
                if name != "timing.py" and not any(DATE.search(r) for r in rows.get(name, []))]
    assert not unlisted, "not in docs/benchmarks.md's table with a measured date: " + "; ".join(unlisted)
    scripts = {p.name for p in (ROOT / "benchmarks").glob("*.py")} - {"timing.py"}
    assert scripts <= set(rows), f"benchmarks without a row in docs/benchmarks.md: {sorted(scripts - set(rows))}"
