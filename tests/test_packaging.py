"""Packaging: the runtime runs without the offline engine's libraries, the import layers hold
(engine <- runtime <- campaign), and the version has one source."""
import ast
import importlib.metadata
import subprocess
import sys

import pytest

import setsynth
from conftest import DATA, ROOT

ENGINE_LIBS = ("cdd", "cdd.gmp", "cvxpy", "clarabel", "highspy")


def test_run_without_engine_libraries(reference, tmp_path):
    """`setsynth run --families` in a process where importing any engine library fails."""
    out = tmp_path / "run.h5"
    code = ("import sys\n"
            f"for m in {ENGINE_LIBS!r}: sys.modules[m] = None   # import m -> ImportError\n"
            "from setsynth.cli.main import main\n"
            f"main(['run', {str(DATA / 'paper_fig3.yaml')!r}, '--families', {str(reference.path)!r},"
            f" '-o', {str(out)!r}])\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert out.exists() and "safe and complete" in r.stdout


def _imports(path, package):
    """Absolute names of the modules a source file imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    parts = package.split(".")
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(parts[:len(parts) - node.level + 1]) if node.level else ""
            mod = ".".join(p for p in (base, node.module or "") if p)
            names += [mod] + [f"{mod}.{a.name}" for a in node.names]
    return names


def _package_of(path, top, dotted):
    rel = path.parent.relative_to(top)
    return ".".join([dotted, *rel.parts])


@pytest.mark.parametrize("folder, dotted, forbidden", [
    ("setsynth", "setsynth", ("setsynth.runtime", "setsynth.campaign", "setsynth.cli")),
    ("runtime", "setsynth.runtime", ("setsynth.campaign", "setsynth.cli")),
    ("campaign", "setsynth.campaign", ("setsynth.cli",)),
])
def test_import_layers(folder, dotted, forbidden):
    """The engine imports neither the runtime nor the campaign nor the CLI; the runtime imports
    neither the campaign nor the CLI; the campaign does not import the CLI."""
    top = ROOT / folder
    bad = []
    for path in sorted(top.rglob("*.py")):
        for name in _imports(path, _package_of(path, top, dotted)):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)}: {name}")
    assert not bad, bad


def test_one_version_source():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert importlib.metadata.version("setsynth") == setsynth.__version__


def test_base_install_is_the_light_runtime():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {d.split(">")[0].split("[")[0].lower() for d in project["dependencies"]}
    engine = {d.split(">")[0].lower() for d in project["optional-dependencies"]["engine"]}
    assert base == {"numpy", "scipy", "h5py", "click", "osqp", "daqp", "ruamel.yaml"}
    assert engine == {"pycddlib", "cvxpy", "clarabel", "highspy"}
