"""The package layering: uvms imports no other package of the project, nothing imports
sims, and no module (tests included) imports a private name from another package."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("uvms", "scanner", "perception", "planning", "control", "sims")
# who may import whom (besides itself and uvms)
ALLOWED = {
    "uvms": set(),
    "scanner": {"uvms"},
    "perception": {"uvms", "scanner"},
    "planning": {"uvms", "scanner", "perception"},
    "control": {"uvms", "scanner", "perception"},
    "sims": {"uvms", "scanner", "perception", "planning", "control"},
}


def _imports(path: pathlib.Path):
    """(module imported, names imported) of every import in the file, nested ones too."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _sources(package):
    return sorted((ROOT / package).rglob("*.py"))


def test_each_package_imports_only_what_lies_below_it():
    bad = []
    for package in PACKAGES:
        for path in _sources(package):
            for module, _ in _imports(path):
                top = module.split(".")[0]
                if top in PACKAGES and top != package and top not in ALLOWED[package]:
                    bad.append(f"{path.relative_to(ROOT)} imports {module}")
    assert not bad, "\n".join(bad)


def test_no_private_name_is_imported_from_another_package():
    bad = []
    files = [p for package in PACKAGES for p in _sources(package)]
    files += sorted((ROOT / "tests").rglob("*.py"))
    for path in files:
        here = path.relative_to(ROOT).parts[0]
        for module, names in _imports(path):
            private = [n for n in names if n.startswith("_")]
            if private and (here == "tests" or module.split(".")[0] != here):
                bad.append(f"{path.relative_to(ROOT)}: {private} from {module}")
    assert not bad, "\n".join(bad)
