"""The repository's own rules: pins in one place, clean notebooks, the CI entry point."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import nbformat
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from environment_file import environment_yml, pinned_requirements  # noqa: E402

NOTEBOOKS = sorted(
    p for folder in ("notebooks", "solutions", "exercises") for p in (ROOT / folder).glob("*.ipynb")
)


def test_environment_yml_agrees_with_requirements():
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    deps = env["dependencies"]
    pip = next(d["pip"] for d in deps if isinstance(d, dict))
    pythons = [d for d in deps if isinstance(d, str) and d.startswith("python")]
    assert pythons == [f"python={sys.version_info.major}.{sys.version_info.minor}"]
    assert pip == pinned_requirements(ROOT / "requirements.txt"), (
        "environment.yml disagrees with requirements.txt: run `make environment`"
    )


def test_environment_yml_is_what_the_script_writes():
    # `make environment` runs tools/environment_file.py (a repository script, not package code).
    assert not (ROOT / "rlcourse" / "course" / "environment_file.py").exists()
    written = environment_yml(pinned_requirements(ROOT / "requirements.txt"))
    assert (ROOT / "environment.yml").read_text() == written, "run `make environment`"
    assert "tools/environment_file.py > environment.yml" in (ROOT / "Makefile").read_text()


def test_every_requirement_is_pinned_exactly():
    for line in pinned_requirements(ROOT / "requirements.txt"):
        assert re.fullmatch(r"[A-Za-z0-9_.\-\[\],]+==[A-Za-z0-9_.+\-]+", line), line
    assert "torch==2.13.0" in pinned_requirements(ROOT / "requirements.txt")


def test_ci_runs_exactly_make_test():
    commands = [
        line.strip()
        for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.strip() and not line.startswith("#") and not line.startswith("set ")
    ]
    assert commands[-1] == "make test"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: str(p.relative_to(ROOT)))
def test_notebook_is_committed_clean_and_valid(path):
    raw = json.loads(path.read_text(encoding="utf-8"))
    nb = nbformat.from_dict(raw)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"cell {i} has outputs: clear them before committing"
            assert cell.execution_count is None, f"cell {i} has an execution count"
    assert nb.metadata["kernelspec"]["name"] == "rlcourse"


def test_each_exercise_notebook_belongs_to_a_lecture():
    names = {
        folder: {p.name for p in NOTEBOOKS if p.parent.name == folder}
        for folder in ("notebooks", "solutions", "exercises")
    }
    assert names["solutions"], "no solution notebooks found"
    assert names["solutions"] == names["exercises"]
    assert names["solutions"] <= names["notebooks"], "each exercise notebook is named after its lecture"
