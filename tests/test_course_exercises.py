"""The registry, the in-notebook check and the exercise builder."""

from __future__ import annotations

import shutil
from pathlib import Path

import nbformat
import numpy as np
import pytest

from rlcourse.course import build
from rlcourse.course.check import ExerciseCheckFailed, check
from rlcourse.course.exercise import run_in_process
from rlcourse.course.exercises import get_exercise, registry

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("exercise_id", sorted(registry()))
def test_reference_passes_its_own_cases(exercise_id):
    exercise = get_exercise(exercise_id)
    cases = exercise.grading_cases(seed=123)
    assert len(cases) > len(exercise.cases), "hidden cases are drawn on top of the public ones"
    result = run_in_process(exercise, exercise.reference, cases)
    assert result.n_passed == len(cases)
    assert result.score == exercise.points


def test_hidden_cases_depend_on_the_seed_only():
    exercise = get_exercise("l01.semi_gradient_td_update")
    a, b, c = (exercise.grading_cases(seed=s) for s in (1, 1, 2))
    assert [x.name for x in a] == [x.name for x in b]
    np.testing.assert_array_equal(a[-1].inputs["w"], b[-1].inputs["w"])
    assert not np.array_equal(a[-1].inputs["w"], c[-1].inputs["w"])


def test_unknown_exercise_suggests_the_closest():
    with pytest.raises(KeyError, match="Did you mean 'l01.tile_indices'"):
        get_exercise("l01.tile_index")


def test_check_reports_a_wrong_answer_with_inputs_expected_got_and_hint(capsys):
    def semi_gradient_td_update(w, x, r, x_next, gamma, alpha, terminated):
        return w + alpha * (r + gamma * w @ x_next - w @ x) * x  # bootstraps at the end

    with pytest.raises(ExerciseCheckFailed, match="1 of 3 cases failed"):
        check("l01.semi_gradient_td_update", semi_gradient_td_update)
    out = capsys.readouterr().out
    assert "[FAILED] terminal transition" in out
    assert "expected: [ 0.5 -1. 0.5] (shape (3,), float64)" in out
    assert "got: [ 0.5 -1. 1.175] (shape (3,), float64)" in out
    assert "hint: When terminated is True" in out
    assert "v_next" not in out  # never the reference's code


def test_check_reports_the_students_exception_and_line(capsys):
    def td_lambda_update(w, e, x, r, x_next, gamma, lam, alpha, terminated):
        e_new = gamma * lam * e + x
        return w + alpha * delta * e_new, e_new  # noqa: F821

    with pytest.raises(ExerciseCheckFailed):
        check("l01.td_lambda_update", td_lambda_update)
    out = capsys.readouterr().out
    assert "NameError: name 'delta' is not defined" in out
    assert "in td_lambda_update: return w + alpha * delta * e_new, e_new" in out


def test_check_passes_and_says_so(capsys):
    check("l01.tile_indices", get_exercise("l01.tile_indices").reference)
    assert "All cases passed." in capsys.readouterr().out


def test_check_explains_a_call_instead_of_a_function():
    with pytest.raises(ExerciseCheckFailed, match="Pass the function without calling it"):
        check("l01.tile_indices", np.array([1, 6]))


def test_check_notes_a_changed_signature(capsys):
    with pytest.raises(ExerciseCheckFailed):
        check("l01.semi_gradient_td_update", lambda w, x: w)
    assert "Keep the signature the exercise gives" in capsys.readouterr().out


SOLUTION = '''def f(x):
    """Double x."""
    ### BEGIN SOLUTION
    y = 2 * x
    return y
    ### END SOLUTION
'''


def _notebook(*sources: str) -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(s) for s in sources]
    return nb


def test_strip_solutions_keeps_signature_and_docstring():
    source, functions = build.strip_solutions(SOLUTION)
    assert functions == ["f"]
    assert source == (
        'def f(x):\n    """Double x."""\n'
        '    raise NotImplementedError("Write `f` here, then run the check below.")\n'
    )


def test_build_tags_the_cells_that_use_a_stub_and_what_they_compute():
    nb = _notebook("import numpy as np", SOLUTION, "check('x', f)", "z = f(3)", "print(z + 1)", "print(2)")
    nb.cells[1].outputs = [nbformat.v4.new_output("stream", text="old")]
    nb.cells[1].execution_count = 4
    out = build.build_exercise(nb, "99_test.ipynb")
    tags = [c.metadata.get("tags", []) for c in out.cells]
    assert tags == [[], [], ["raises-exception"], ["raises-exception"], ["raises-exception"], []]
    assert out.cells[1].outputs == [] and out.cells[1].execution_count is None
    assert "### BEGIN SOLUTION" in nb.cells[1].source, "the source notebook is left unchanged"


def test_build_tags_cells_that_use_a_class_whose_method_is_stubbed():
    cls = "class Tree:\n    def add(self, x):\n        ### BEGIN SOLUTION\n        return x\n        ### END SOLUTION\n"
    out = build.build_exercise(_notebook(cls, "check('x', Tree)", "t = Tree()"), "99_test.ipynb")
    assert [c.metadata.get("tags", []) for c in out.cells] == [[], ["raises-exception"], ["raises-exception"]]


def test_build_rejects_malformed_markers():
    with pytest.raises(build.BuildError, match="has no '### END SOLUTION'"):
        build.strip_solutions("def f():\n    ### BEGIN SOLUTION\n    return 1\n")
    with pytest.raises(build.BuildError, match="without a '### BEGIN SOLUTION'"):
        build.strip_solutions("### END SOLUTION\n")
    with pytest.raises(build.BuildError, match="no '### BEGIN SOLUTION' block"):
        build.build_exercise(_notebook("x = 1"), "99_test.ipynb")


def test_stub_raises_not_implemented_and_check_says_so(capsys):
    source, _ = build.strip_solutions(
        build.read_notebook(ROOT / "solutions" / "01_linear_function_approximation.ipynb").cells[3].source
    )
    namespace: dict = {"np": np}
    exec(source, namespace)
    with pytest.raises(ExerciseCheckFailed):
        check("l01.semi_gradient_td_update", namespace["semi_gradient_td_update"])
    assert "not implemented yet" in capsys.readouterr().out


def test_exercises_folder_is_fresh_and_stale_copies_are_caught(tmp_path):
    assert build.stale(ROOT) == []
    assert build.registry_problems(ROOT) == []
    for folder in ("solutions", "exercises"):
        shutil.copytree(ROOT / folder, tmp_path / folder)
    target = next((tmp_path / "exercises").glob("*.ipynb"))
    nb = nbformat.read(target, as_version=4)
    nb.cells[0].source += "\nedited by hand"
    nbformat.write(nb, target)
    (tmp_path / "exercises" / "02_orphan.ipynb").write_text(target.read_text())
    problems = build.stale(tmp_path)
    assert any("stale" in p for p in problems)
    assert any("02_orphan.ipynb has no source" in p for p in problems)
    build.build_all(tmp_path)
    assert build.stale(tmp_path) == ["exercises/02_orphan.ipynb has no source in solutions/"]


def test_cli_check_fails_on_a_stale_folder(tmp_path, capsys):
    from rlcourse.course.cli import main

    shutil.copytree(ROOT / "solutions", tmp_path / "solutions")
    (tmp_path / "exercises").mkdir()
    assert main(["exercises", "check", "--root", str(tmp_path)]) == 1
    assert "is missing" in capsys.readouterr().out
    assert main(["exercises", "build", "--root", str(tmp_path)]) == 0
    assert main(["exercises", "check", "--root", str(tmp_path)]) == 0
