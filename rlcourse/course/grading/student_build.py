"""The student build: a copy of the package in which the graded references are absent.

A submission imports this copy, never the real package. Every registered exercise's
reference, and every function of the package it calls (followed by name, through the
module it lives in, and through methods of the package's classes it calls by attribute),
has its body replaced by a ``raise NotAvailableWhileGrading``; the source text is not in
the copy either. Calling the reference while graded is then impossible, not detected:
no monitor to switch off, no code object to copy. Training loops and other blocks stay,
so a capstone that plugs the student's function into a loop still runs.

The exercise modules themselves keep only their imports, definitions and call-free
assignments (their ``run`` functions), so that importing one does not compute its cases
with the references.
"""

from __future__ import annotations

import ast
import compileall
import importlib
import inspect
import os
import shutil
import types
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import rlcourse
from rlcourse.course.exercise import Exercise, call_with_inputs

PACKAGE = Path(rlcourse.__file__).resolve().parent
MACHINERY = ("rlcourse.course.",)  # the grading machinery itself is never stripped
EXERCISE_MODULES = "rlcourse.course.exercises.l"

STUB = "raise __import__('rlcourse.course.grading.student_build', fromlist=['x']).NotAvailableWhileGrading({name!r})"


class NotAvailableWhileGrading(RuntimeError):
    """Raised by a reference implementation (or a helper of one) inside a graded submission."""

    def __init__(self, name: str) -> None:
        super().__init__(
            f"`{name}` is the course's reference implementation (or a helper of it) and is not "
            "available while grading: write the function yourself"
        )


def _in_package(obj: Any) -> bool:
    module = getattr(obj, "__module__", None) or ""
    return module == "rlcourse" or module.startswith("rlcourse.")


def _strippable(obj: Any) -> bool:
    module = getattr(obj, "__module__", "") or ""
    return _in_package(obj) and (not module.startswith(MACHINERY) or module.startswith(EXERCISE_MODULES))


def _names(code: types.CodeType) -> set[str]:
    """Every global and attribute name a code object (and its nested code) refers to."""
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _names(const)
    return names


def given_names(notebooks: Iterable[Path]) -> set[tuple[str, str]]:
    """``(module, qualname)`` of what the exercise notebooks import from the package: the
    tools a student is handed (``flat_grad`` in lecture 06), which the build keeps, and of
    the methods of the classes among them."""
    import json

    given: set[tuple[str, str]] = set()
    for path in notebooks:
        cells = json.loads(Path(path).read_text(encoding="utf-8")).get("cells", [])
        for cell in cells:
            if cell.get("cell_type") != "code":
                continue
            source = cell.get("source", "")
            try:
                tree = ast.parse("".join(source) if isinstance(source, list) else source)
            except SyntaxError:
                continue
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("rlcourse."):
                    try:
                        module = importlib.import_module(node.module)
                    except ImportError:
                        continue
                    for alias in node.names:
                        obj = getattr(module, alias.name, None)
                        if inspect.isfunction(obj) or inspect.isclass(obj):
                            given.add((obj.__module__, obj.__qualname__))
                        if inspect.isclass(obj):
                            given |= {(obj.__module__, f"{obj.__qualname__}.{k}") for k in vars(obj)}
    return given


def needed_by_runners(exercises: Iterable[Exercise]) -> set[tuple[str, str]]:
    """``(module, qualname)`` of what the exercises' own ``run`` functions may call in the
    worker: the functions they name, and every method of the package classes they use
    (lecture 07's actor-loss runner builds an actor whose sample calls another exercise's
    reference). The build keeps these, or the runner could not work."""
    found: set[tuple[str, str]] = set()
    todo: list[Any] = [e.run for e in exercises if e.run is not call_with_inputs]
    while todo:
        fn = inspect.unwrap(todo.pop())
        if not inspect.isfunction(fn) or not _in_package(fn):
            continue
        key = (fn.__module__, fn.__qualname__)
        if key in found:
            continue
        found.add(key)
        for name in _names(fn.__code__):
            obj = fn.__globals__.get(name)
            if inspect.isfunction(obj):
                todo.append(obj)
            elif inspect.isclass(obj) and _in_package(obj):
                for klass in obj.__mro__:
                    if _in_package(klass):
                        todo += [v for v in vars(klass).values() if inspect.isfunction(v)]
    return found


def stripped_functions(
    exercises: Iterable[Exercise], given: set[tuple[str, str]] = frozenset()
) -> set[tuple[str, str]]:
    """``(module, qualname)`` of every function the build removes: the references and
    the package's functions and methods they call, transitively, except the ``given``
    tools (a reference itself is never given)."""
    found: set[tuple[str, str]] = set()
    todo: list[Any] = []
    roots: set[tuple[str, str]] = set()
    for exercise in exercises:
        ref = exercise.reference
        todo += [v for v in vars(ref).values() if inspect.isfunction(v)] if inspect.isclass(ref) else [ref]
    roots = {(f.__module__, f.__qualname__) for f in todo}
    while todo:
        fn = inspect.unwrap(todo.pop())
        if not inspect.isfunction(fn) or not _strippable(fn):
            continue
        key = (fn.__module__, fn.__qualname__)
        if key in found or (key in given and key not in roots):
            continue
        found.add(key)
        names = _names(fn.__code__)
        classes = []
        for name in names:
            obj = fn.__globals__.get(name)
            if inspect.isfunction(obj):
                todo.append(obj)
            elif inspect.isclass(obj) and _in_package(obj):
                classes.append(obj)
        if "." in fn.__qualname__:  # a method: its own class's methods called through self
            owner = fn.__globals__.get(fn.__qualname__.split(".")[0])
            if inspect.isclass(owner):
                classes.append(owner)
        # a method called by attribute (tree.find) on a package class the code names
        for cls in classes:
            for klass in cls.__mro__:
                if _in_package(klass):
                    todo += [v for k, v in vars(klass).items() if k in names and inspect.isfunction(v)]
        todo += _helpers_through(fn, names)
    return found


def _helpers_through(fn: types.FunctionType, names: set[str]) -> list[Any]:
    """Package classes reached through a helper: ``_tree_of(nodes).find(u)`` names ``find``."""
    out = []
    for name in names:
        obj = fn.__globals__.get(name)
        if inspect.isfunction(obj) and _in_package(obj):
            for inner in _names(obj.__code__):
                cls = obj.__globals__.get(inner)
                if inspect.isclass(cls) and _in_package(cls):
                    for klass in cls.__mro__:
                        if _in_package(klass):
                            out += [v for k, v in vars(klass).items() if k in names and inspect.isfunction(v)]
    return out


class _Strip(ast.NodeTransformer):
    """Replace the bodies of the named functions (by qualname) with the stub."""

    def __init__(self, qualnames: set[str]) -> None:
        self.qualnames, self.scope = qualnames, []

    def _visit_def(self, node: Any) -> Any:
        self.scope.append(node.name)
        qualname = ".".join(self.scope)
        self.generic_visit(node)
        self.scope.pop()
        if qualname in self.qualnames:
            doc = ast.get_docstring(node, clean=False)
            body = [ast.Expr(ast.Constant(doc))] if doc else []
            node.body = body + ast.parse(STUB.format(name=qualname)).body
        return node

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _visit_def


def _exercise_module(tree: ast.Module) -> ast.Module:
    """Keep imports, definitions and the assignments that call nothing and name only what
    is kept (``_A = np.array``); drop the exercises, whose cases call the references."""
    import builtins

    defined, keep = set(dir(builtins)), []
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            defined |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.FunctionDef | ast.ClassDef):
            defined.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:
            calls = any(isinstance(n, ast.Call) for n in ast.walk(node.value))
            names = {n.id for n in ast.walk(node.value) if isinstance(n, ast.Name)}
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if calls or not names <= defined or not all(isinstance(t, ast.Name) for t in targets):
                continue
            defined |= {t.id for t in targets}
        else:
            continue
        keep.append(node)
    tree.body = keep
    return tree


def watched_references(exercises: Iterable[Exercise]) -> set[tuple[str, str]]:
    """The references the build must keep (an exercise's runner needs them): for those
    exercises the worker falls back to watching calls of the reference, as a monitor in
    the submission's own process (which a determined submission can switch off)."""
    exercises = list(exercises)
    refs = {(e.reference.__module__, e.reference.__qualname__) for e in exercises}
    return refs & needed_by_runners(exercises)


def build(dest: Path, exercises: Iterable[Exercise], notebooks: Iterable[Path] = ()) -> Path:
    """Write the student build of the package under ``dest``; returns the folder to put
    first on ``sys.path``. Readable by every user (the sandbox's user is not the grader's).

    ``notebooks``: the exercise notebooks of the lecture; what they import from the
    package is kept.
    """
    exercises = list(exercises)
    strip = stripped_functions(exercises, given_names(notebooks)) - needed_by_runners(exercises)
    by_module: dict[str, set[str]] = {}
    for module, qualname in strip:
        by_module.setdefault(module, set()).add(qualname)
    root = dest / "site"
    target = root / "rlcourse"
    shutil.copytree(PACKAGE, target)  # with __pycache__: copy2 keeps mtimes, so those stay valid
    for path in target.rglob("*.py"):
        module = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        is_exercises = module.startswith(EXERCISE_MODULES)
        if module not in by_module and not is_exercises:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        tree = _Strip(by_module.get(module, set())).visit(tree)
        if is_exercises:
            tree = _exercise_module(tree)
        path.write_text(ast.unparse(ast.fix_missing_locations(tree)) + "\n", encoding="utf-8")
    # Compiled once here (only what has no valid .pyc yet): the sandbox is read-only, and
    # compiling the sources afresh in every worker would cost each submission seconds.
    compileall.compile_dir(root, quiet=2, workers=1)
    for folder, _dirs, files in os.walk(root):
        os.chmod(folder, 0o755)
        for name in files:
            os.chmod(os.path.join(folder, name), 0o644)
    os.chmod(dest, 0o755)
    return root
