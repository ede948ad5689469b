"""The layout of tests/: test modules hold tests, shared helpers live in tests/support/, and no test
module imports another (pytest imports a test module once as a test file; importing it again from
another test runs its module fixtures and collection side effects twice, and ties the two files'
refactorings together)."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _imported_modules(path: Path) -> set[str]:
    """Top-level names of every module that ``path`` imports (also inside functions)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _test_files() -> list[Path]:
    return sorted(TESTS.glob("test_*.py"))


def test_tests_folder_holds_only_tests_conftest_and_support() -> None:
    stray = sorted(
        p.name for p in TESTS.glob("*.py") if not p.name.startswith("test_") and p.name != "conftest.py"
    )
    assert not stray, f"helpers belong in tests/support/: {stray}"
    assert (TESTS / "support" / "__init__.py").is_file()
    assert not list((TESTS / "support").rglob("test_*.py")), "test modules belong in tests/, not support/"


def test_no_test_module_imports_another() -> None:
    tests = {p.stem for p in _test_files()}
    bad = {
        path.name: sorted(m for m in _imported_modules(path) if m.split(".")[0] in tests)
        for path in _test_files()
    }
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, f"test modules importing test modules (move what they share to tests/support/): {bad}"


def test_support_does_not_import_test_modules() -> None:
    tests = {p.stem for p in _test_files()}
    for path in sorted((TESTS / "support").rglob("*.py")):
        bad = sorted(m for m in _imported_modules(path) if m.split(".")[0] in tests)
        assert not bad, f"{path.relative_to(TESTS)} imports test modules {bad}"


def test_the_check_sees_an_import_of_a_test_module(tmp_path: Path) -> None:
    bad = tmp_path / "test_x.py"
    bad.write_text("def test_a():\n    from test_predict import trained\n", encoding="utf-8")
    assert "test_predict" in _imported_modules(bad)
