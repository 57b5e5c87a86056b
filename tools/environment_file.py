"""Write ``environment.yml`` for conda users from ``requirements.txt``, the single place
where versions are pinned: ``python tools/environment_file.py > environment.yml`` (what
``make environment`` runs). A test fails when the two disagree.

A repository script, not part of the package: students never need it."""

from __future__ import annotations

import sys
from pathlib import Path

PYTHON = "3.11"


def pinned_requirements(path: Path) -> list[str]:
    """The requirement lines of a requirements file, without comments and blank lines."""
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(line)
    return lines


def environment_yml(requirements: list[str]) -> str:
    """The text of a conda environment with this Python and these pip requirements."""
    body = "\n".join(f"      - {r}" for r in requirements)
    return (
        "# Generated from requirements.txt by `make environment`; do not edit by hand.\n"
        "# conda env create -f environment.yml && conda activate rlcourse && pip install --no-deps -e .\n"
        "name: rlcourse\n"
        "channels:\n"
        "  - conda-forge\n"
        "dependencies:\n"
        f"  - python={PYTHON}\n"
        "  - pip\n"
        "  - pip:\n"
        f"{body}\n"
    )


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[1]
    sys.stdout.write(environment_yml(pinned_requirements(root / "requirements.txt")))
