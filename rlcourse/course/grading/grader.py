"""``rlcourse grade``: grade a folder of submitted exercise notebooks.

For every submission, and every exercise of the lecture, the grader draws the cases (the
public ones plus hidden ones from the instructor's seed), computes the expected values
with the reference implementation *in this process*, asks the submission's worker for its
function's values, and compares. Results are written per submission, atomically, so that
a run that is stopped at any moment resumes where it was.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import json
import os
import re
import threading
import time
import traceback
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rlcourse
from rlcourse.course.exercise import CaseResult, Exercise, ExerciseResult, judge
from rlcourse.course.exercises import lecture_exercises
from rlcourse.course.grading.session import Limits, Session
from rlcourse.course.values import decode, encode

LECTURE_NOTEBOOK = re.compile(r"^\d\d_")
MAX_FATAL_CALLS = 2


@dataclass(frozen=True)
class GradingConfig:
    """What a grading run is asked to do.

    Attributes:
        lecture: the two-digit lecture number, e.g. ``"01"``.
        out: the folder for grades.csv, feedback, Gradescope results and per-submission results.
        seed: the instructor's seed for the hidden cases.
        jobs: how many submissions are graded at once.
        n_hidden: hidden cases per exercise, on top of the public ones.
        limits: time, memory and output limits of each submission's process.
    """

    lecture: str
    out: Path
    seed: int = 0
    jobs: int = 1
    n_hidden: int = 4
    limits: Limits = field(default_factory=Limits)

    def fingerprint(self) -> str:
        """Changes when anything that could change a grade changes (not ``jobs``)."""
        settings = [self.lecture, self.seed, self.n_hidden, repr(self.limits), _package_digest()]
        return hashlib.sha256(json.dumps(settings).encode()).hexdigest()[:16]


@functools.cache
def _package_digest() -> str:
    """A hash of the package's source: the references and their building blocks (read once)."""
    h = hashlib.sha256(rlcourse.__version__.encode())
    for path in sorted(Path(rlcourse.__file__).parent.rglob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Submission:
    """One student's notebook (``path`` may be missing or broken: that is graded too)."""

    student: str
    path: Path


def find_submissions(paths: Iterable[Path | str], lecture: str) -> list[Submission]:
    """Submissions from notebook files and folders of them.

    A file is one submission; the student id is its name without ``.ipynb``, or, for a
    file named like the lecture notebook (``01_topic.ipynb``), the name of its folder. A
    folder holds one submission per ``.ipynb`` file and per subfolder (whose notebook is
    the one named ``NN_*.ipynb`` for this lecture, or its only notebook).
    """
    found: list[Submission] = []
    for path in map(Path, paths):
        if path.is_dir():
            for child in sorted(path.iterdir()):
                if child.is_dir() and not child.name.startswith("."):
                    found.append(Submission(_safe(child.name), _notebook_in(child, lecture)))
                elif child.suffix == ".ipynb":
                    found.append(Submission(_student_of(child), child))
        else:
            found.append(Submission(_student_of(path), path))
    seen: dict[str, int] = {}
    unique = []
    for sub in found:
        n = seen.get(sub.student, 0)
        seen[sub.student] = n + 1
        unique.append(sub if n == 0 else Submission(f"{sub.student}-{n + 1}", sub.path))
    return unique


def _student_of(path: Path) -> str:
    name = path.name[: -len(".ipynb")] if path.name.endswith(".ipynb") else path.name
    if LECTURE_NOTEBOOK.match(name) and path.parent.name:
        name = path.parent.name
    return _safe(name)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.@+-]", "_", name).strip(".") or "unnamed"


def _notebook_in(folder: Path, lecture: str) -> Path:
    notebooks = sorted(folder.rglob("*.ipynb"))
    notebooks = [p for p in notebooks if ".ipynb_checkpoints" not in p.parts]
    for p in notebooks:
        if p.name.startswith(f"{lecture}_"):
            return p
    return notebooks[0] if len(notebooks) == 1 else folder / f"{lecture}_(no notebook found).ipynb"


class NotebookProblem(Exception):
    """The submission cannot be read as a notebook."""


def code_cells(path: Path) -> list[str]:
    """The sources of the notebook's code cells, in order; lenient about the rest."""
    if not path.exists():
        raise NotebookProblem(f"no notebook was found (looked for {path.name})")
    raw = path.read_bytes()
    if len(raw) > 50 * 1024 * 1024:
        raise NotebookProblem(
            f"the notebook is {len(raw) // 2**20} MB; clear its outputs and hand it in again"
        )
    try:
        nb = json.loads(raw.decode("utf-8", errors="replace"))
    except json.JSONDecodeError as exc:
        raise NotebookProblem(f"the file is not valid JSON ({exc}); was it saved from Jupyter?") from exc
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list):
        raise NotebookProblem("the file is JSON but not a Jupyter notebook (it has no list of cells)")
    cells = []
    for cell in nb["cells"]:
        if isinstance(cell, dict) and cell.get("cell_type") == "code":
            source = cell.get("source", "")
            cells.append("".join(source) if isinstance(source, list) else str(source))
    return cells


def grade_submission(sub: Submission, config: GradingConfig, exercises: list[Exercise]) -> dict[str, Any]:
    """Grade one submission; returns its result record. Never raises for a bad submission."""
    started = time.monotonic()
    notes: list[str] = []
    results: list[ExerciseResult] = []
    session = None
    try:
        cells = code_cells(sub.path)
    except NotebookProblem as problem:
        cells, notes = None, [str(problem)]
    try:
        if cells is not None:
            session = Session(cells, config.limits)
        for exercise in exercises:
            results.append(_grade_exercise(exercise, session, config, notes))
    finally:
        if session is not None:
            session.close()
    if session is not None:
        notes = session.notes + notes
    return _record(sub, config, results, notes, time.monotonic() - started)


def _grade_exercise(
    exercise: Exercise, session: Session | None, config: GradingConfig, notes: list[str]
) -> ExerciseResult:
    cases = exercise.grading_cases(config.seed, config.n_hidden)
    if session is None:
        return ExerciseResult(exercise, tuple(CaseResult(c, "not run", notes[0]) for c in cases))
    outcomes: list[CaseResult] = []
    used_reference = False
    fatal = 0  # calls that timed out or ended the process
    for k, case in enumerate(cases):
        if fatal >= MAX_FATAL_CALLS:
            reason = f"not run: the function timed out or ended its process on {fatal} earlier cases"
            outcomes.append(CaseResult(case, "not run", reason))
            continue
        expected = exercise.expected(case)
        event = session.call(exercise.id, exercise.function, k, encode(case.inputs))
        status = event.get("status")
        used_reference |= bool(event.get("reference_used"))
        if status == "missing":
            return _missing(exercise, cases, session)
        if status == "ok":
            try:
                got = decode(event.get("value"))
            except Exception:  # a malformed value is a wrong value, not a grader crash
                outcomes.append(CaseResult(case, "failed", "the returned value could not be read"))
                continue
            outcomes.append(judge(exercise, case, expected, got))
        elif status in ("timeout", "died"):
            fatal += 1
            reason = event.get("error") or f"the call ran past its {config.limits.call_s:g} s limit"
            outcomes.append(CaseResult(case, "error", str(reason)))
        elif status == "tampered":
            outcomes.append(
                CaseResult(case, "error", "the call removed the grader's call monitor (sys.setprofile)")
            )
        else:
            outcomes.append(CaseResult(case, "error", str(event.get("error", "unknown error"))))
    if used_reference:
        note = (
            f"`{exercise.function}` is, or calls, the course's reference implementation "
            f"(`{exercise.reference.__module__}.{exercise.reference.__name__}`): 0 points for this exercise."
        )
        return ExerciseResult(
            exercise, tuple(CaseResult(c.case, "not counted", note) for c in outcomes), note
        )
    return ExerciseResult(exercise, tuple(outcomes))


def _missing(exercise: Exercise, cases: list, session: Session) -> ExerciseResult:
    import difflib

    close = difflib.get_close_matches(exercise.function, session.functions, n=3, cutoff=0.6)
    note = f"no function named `{exercise.function}` was defined."
    if close:
        note += f" Did you rename it? Found: {', '.join(f'`{c}`' for c in close)}. Keep the name the exercise gives."
    return ExerciseResult(exercise, tuple(CaseResult(c, "not run", note) for c in cases), note)


def _record(
    sub: Submission, config: GradingConfig, results: list[ExerciseResult], notes: list[str], seconds: float
) -> dict[str, Any]:
    return {
        "student": sub.student,
        "file": str(sub.path),
        "sha256": _sha256(sub.path),
        "fingerprint": config.fingerprint(),
        "lecture": config.lecture,
        "seed": config.seed,
        "notes": notes,
        "seconds": round(seconds, 3),
        "exercises": [
            {
                "id": r.exercise.id,
                "score": r.score,
                "points": r.exercise.points,
                "passed": r.n_passed,
                "cases": len(r.results),
                "report": r.report(markdown=True),
                "statuses": [c.status for c in r.results],
            }
            for r in results
        ],
        "total": round(sum(r.score for r in results), 6),
        "max_total": sum(r.exercise.points for r in results),
    }


def _sha256(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return "missing"


# -- output ------------------------------------------------------------------------


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def feedback_markdown(record: dict[str, Any]) -> str:
    lines = [
        f"# Lecture {record['lecture']} feedback for {record['student']}",
        "",
        f"**Total: {record['total']:g} / {record['max_total']:g} points**",
        "",
    ]
    if record["notes"]:
        lines += ["## About your notebook", ""] + [f"- {n}" for n in record["notes"]] + [""]
    for ex in record["exercises"]:
        lines += [ex["report"], ""]
    return "\n".join(lines)


def gradescope_results(record: dict[str, Any]) -> str:
    tests = [
        {"name": ex["id"], "score": ex["score"], "max_score": ex["points"], "output": ex["report"]}
        for ex in record["exercises"]
    ]
    return json.dumps(
        {
            "score": record["total"],
            "output": "\n".join(record["notes"]),
            "tests": tests,
            "visibility": "visible",
        },
        indent=2,
    )


def write_grades_csv(out: Path, records: list[dict[str, Any]], exercises: list[Exercise]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    max_total = sum(e.points for e in exercises)
    writer.writerow(
        ["student"] + [f"{e.id} ({e.points:g})" for e in exercises] + [f"total ({max_total:g})", "problems"]
    )
    for record in sorted(records, key=lambda r: r["student"]):
        scores = {ex["id"]: ex["score"] for ex in record["exercises"]}
        writer.writerow(
            [record["student"]]
            + [f"{scores.get(e.id, 0):g}" for e in exercises]
            + [f"{record['total']:g}", "; ".join(record["notes"])[:300]]
        )
    _write_atomically(out / "grades.csv", buffer.getvalue())


def _load(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


@dataclass
class GradeRun:
    """What a run did: the records by student, and how many it graded and reused."""

    records: dict[str, dict[str, Any]]
    graded: int = 0
    reused: int = 0
    internal_errors: int = 0


def grade(submissions: Iterable[Path | str], config: GradingConfig, log: Any = print) -> GradeRun:
    """Grade submissions into ``config.out``; resumable, parallel, and never losing a grade.

    Submissions whose file and grading setup are unchanged since a previous run into the
    same folder are not graded again.
    """
    exercises = lecture_exercises(config.lecture)
    if not exercises:
        raise ValueError(f"lecture {config.lecture!r} has no exercises (try `rlcourse exercises list`)")
    subs = find_submissions(submissions, config.lecture)
    out = config.out
    (out / "results").mkdir(parents=True, exist_ok=True)
    fingerprint = config.fingerprint()
    run = GradeRun(records={})
    todo = []
    for sub in subs:
        previous = _load(out / "results" / f"{sub.student}.json")
        if (
            previous
            and previous.get("fingerprint") == fingerprint
            and previous.get("sha256") == _sha256(sub.path)
        ):
            run.records[sub.student] = previous
            run.reused += 1
        else:
            todo.append(sub)
    lock = threading.Lock()
    write_grades_csv(out, list(run.records.values()), exercises)
    if run.reused:
        log(f"{run.reused} submission(s) unchanged since the last run: kept their results")

    def work(sub: Submission) -> None:
        try:
            record = grade_submission(sub, config, exercises)
        except Exception:  # a bug of ours: the other submissions still get graded
            record = _record(sub, config, [], [f"internal grader error:\n{traceback.format_exc()}"], 0.0)
            record["internal_error"] = True
        _write_atomically(out / "feedback" / f"{sub.student}.md", feedback_markdown(record))
        _write_atomically(out / "gradescope" / sub.student / "results.json", gradescope_results(record))
        _write_atomically(out / "results" / f"{sub.student}.json", json.dumps(record, indent=1))
        with lock:
            run.records[sub.student] = record
            run.graded += 1
            run.internal_errors += bool(record.get("internal_error"))
            write_grades_csv(out, list(run.records.values()), exercises)
            log(
                f"[{run.graded}/{len(todo)}] {sub.student}: {record['total']:g}/{record['max_total']:g}"
                f" ({record['seconds']:.1f} s)"
            )

    with ThreadPoolExecutor(max_workers=max(1, config.jobs)) as pool:
        list(pool.map(work, todo))
    return run
