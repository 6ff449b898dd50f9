"""The library never imports the CLI: an import-graph check over sam/ (ast, so lazy imports count too)."""
import ast
from pathlib import Path

SAM = Path(__file__).resolve().parents[1] / "sam"


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def test_library_does_not_import_the_cli():
    offenders = {str(p.relative_to(SAM.parent)): sorted(m for m in imported_modules(p) if m.split(".")[0] == "samcli")
                 for p in SAM.rglob("*.py")}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, offenders


def test_the_check_sees_a_lazy_cli_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from samcli.common import progress_bar\n")
    assert "samcli.common" in imported_modules(f)
