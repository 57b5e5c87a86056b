"""The ``rlcourse`` command.

rlcourse exercises build     write exercises/ from solutions/
rlcourse exercises check     fail when exercises/ is stale or disagrees with the registry
rlcourse exercises list      the registered exercises and their points
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rlcourse.course import build


def _exercises(args: argparse.Namespace) -> int:
    root = Path(args.root).resolve()
    if not (root / "solutions").is_dir():
        print(f"error: {root} has no solutions/ folder; run this from the course's top folder or pass --root")
        return 2
    try:
        if args.action == "build":
            for path in build.build_all(root):
                print(f"wrote {path.relative_to(root)}")
            return 0
        if args.action == "list":
            from rlcourse.course.exercises import registry

            for exercise in registry().values():
                print(f"{exercise.id:45s} {exercise.points:g} points, {len(exercise.cases)} public cases")
            return 0
        problems = build.stale(root) + build.registry_problems(root)
    except build.BuildError as exc:
        print(f"error: {exc}")
        return 1
    if problems:
        print("exercises/ does not match solutions/ and the registry:")
        for p in problems:
            print(f"  - {p}")
        print("Fix the solution notebook or the registry, then run `rlcourse exercises build`.")
        return 1
    print(f"exercises/ is up to date with solutions/ ({len(build.solution_notebooks(root))} notebooks)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rlcourse", description="The rlcourse command line.")
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("exercises", help="build and check the exercise notebooks")
    ex.add_argument("action", choices=["build", "check", "list"])
    ex.add_argument("--root", default=".", help="the course's top folder (default: here)")
    ex.set_defaults(func=_exercises)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
