"""The manual: a short README, every results table naming the command that made it, no Markdown in
the package data, and no dead relative link."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_readme_is_short_and_has_the_two_quick_start_commands_ci_runs():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmd = next(line for line in ci.splitlines() if "pytest" in line)
    assert test_cmd in text
    assert "&& .venv/bin/python -m eval --out out" in text


def test_every_results_table_names_its_command_first():
    files = sorted((ROOT / "docs" / "results").glob("*.md"))
    assert files
    for f in files:
        first = f.read_text().splitlines()[0]
        assert re.fullmatch(r"<!-- python -m (eval|millenv)[\w.]* .*-->", first), (f.name, first)
        assert "/tmp/" not in first and "/work/" not in first


def test_no_markdown_in_the_package_data():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = [p for pats in cfg["tool"]["setuptools"]["package-data"].values() for p in pats]
    assert not any(p.endswith(".md") for p in patterns)


def test_relative_links_resolve():
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md"),
             ROOT / "agents" / "policies" / "README.md"]
    dead = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                dead.append(f"{page.relative_to(ROOT)} -> {target}")
    assert dead == []
