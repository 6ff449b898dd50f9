"""Layers that only look down, checked on the import graph of sam/ (ast, so lazy and relative imports count):
the library never imports the CLI, and sam/io (file formats) imports neither sam/model nor sam/features."""
import ast
from pathlib import Path

SAM = Path(__file__).resolve().parents[1] / "sam"


def imported_modules(path: Path, root: Path = SAM.parent) -> set[str]:
    """Absolute names of every module `path` imports; relative imports resolved against its package."""
    package = list(path.relative_to(root).with_suffix("").parts)[:-1] if path.is_relative_to(root) else []
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names.add(module)
            if not node.module:  # from . import x: x may be a module
                names |= {f"{module}.{a.name}" for a in node.names}
    return names


def _offenders(files, forbidden) -> dict:
    out = {str(p.relative_to(SAM.parent)): sorted(m for m in imported_modules(p) if forbidden(m)) for p in files}
    return {k: v for k, v in out.items() if v}


def test_library_does_not_import_the_cli():
    assert not (bad := _offenders(SAM.rglob("*.py"), lambda m: m.split(".")[0] == "samcli")), bad


def test_file_formats_do_not_import_the_model_or_the_features():
    below = ("sam.model", "sam.features")
    assert not (bad := _offenders((SAM / "io").rglob("*.py"), lambda m: m.startswith(below))), bad


def test_the_check_sees_lazy_and_relative_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from samcli.common import progress_bar\n")
    assert "samcli.common" in imported_modules(f)
    pkg = tmp_path / "sam" / "io"
    pkg.mkdir(parents=True)
    (pkg / "x.py").write_text("from ..model import SAM\nfrom . import atomic\n")
    assert {"sam.model", "sam.io.atomic"} <= imported_modules(pkg / "x.py", tmp_path)


def test_training_imports_metrics_not_evaluation_pipelines():
    train = lambda m: m.startswith("sam.eval") and m != "sam.eval.metrics"  # noqa: E731
    assert not (bad := _offenders((SAM / "train").rglob("*.py"), train)), bad
