"""The shape of the code: the machinery is one package, `keras_dqn`, that imports nothing of
the checkout's top-level files; its core imports no report package, no module imports itself
back through others, and no core function is longer than a screen."""
import ast
import re

import pytest

from tests.conftest import ROOT

PACKAGE = "keras_dqn"
# the checkout's top-level files, the seeds' names (main.py, network.py, agent.py, car_racing/)
FACADES = sorted({p.stem for p in ROOT.glob("*.py")} - {"setup"}) + [
    "car_racing" if p.stem == "__init__" else f"car_racing.{p.stem}"
    for p in sorted((ROOT / "car_racing").glob("*.py"))]
# the names the package's modules had at the top level before version 0.3
OLD_TOP_LEVEL = {p.stem for p in (ROOT / PACKAGE).glob("*.py")} | {"sweep", "car_racing"}
PLUGINS = [f"{PACKAGE}.car_racing"]
LONGEST = 50  # lines of a function, its docstring included


def module_path(name):
    path = ROOT / (name.replace(".", "/") + ".py")
    return path if path.exists() else ROOT / name.replace(".", "/") / "__init__.py"


def package_modules():
    """Every module of the package, found on disk (as the wheel's packages are)."""
    names = []
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def is_plugin(name):
    return any(name == r or name.startswith(r + ".") for r in PLUGINS)


CORE = [name for name in package_modules() if not is_plugin(name)]


def project_modules():
    return package_modules() + FACADES


def imports(name):
    """Every project module `name` imports, at its top or inside a function."""
    found = set()
    known = set(project_modules())
    for node in ast.walk(ast.parse(module_path(name).read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        found |= {target for target in targets if target in known}
    return found - {name}


def test_the_graph_helper_sees_a_function_level_import():
    assert "keras_dqn.car_racing.network" in imports("keras_dqn.car_racing")  # in car_cnn()


def test_the_package_is_found_whole():
    assert {"keras_dqn.sum_tree", "keras_dqn.sweep.trial", "keras_dqn.car_racing.car_dqn",
            "keras_dqn.main"} <= set(package_modules())


@pytest.mark.parametrize("name", CORE)
def test_the_core_imports_no_report_package(name):
    plugins = {target for target in imports(name) if is_plugin(target)}
    assert not plugins, f"{name} imports {sorted(plugins)}"


@pytest.mark.parametrize("name", package_modules())
def test_the_package_imports_none_of_the_top_level_files(name):
    back = imports(name) & set(FACADES)
    assert not back, f"{name} imports the checkout's {sorted(back)}: point it into {PACKAGE}"


def project_files(*folders):
    """The .py files under `folders`, not those of the benches' own venvs (bench/.sb3-venv,
    bench/.gpu-venv) or any other hidden folder."""
    return sorted(str(p.relative_to(ROOT)) for folder in folders
                  for p in (ROOT / folder).rglob("*.py")
                  if not any(part.startswith(".") for part in p.relative_to(ROOT).parts))


@pytest.mark.parametrize("path", project_files(PACKAGE, "bench", "tests", "docs"))
def test_no_bare_import_of_a_module_that_moved_into_the_package(path):
    """`import cli` or `from config import ...`, in code or in a code string run by a
    subprocess, finds nothing once the modules live in keras_dqn/ (the checkout's own top-level
    files aside: `import main` is the thesis's main.py)."""
    text = (ROOT / path).read_text()
    one = r"[\w.]+(?:\s+as\s+\w+)?"
    found = re.findall(rf"(?:^|[;\n\"']\s*)(?:import|from)\s+({one}(?:\s*,\s*{one})*)", text)
    names = {name.split()[0] for group in found for name in re.split(r"\s*,\s*", group)}
    names |= set(re.findall(r"__import__\(\s*[\"']([\w.]+)[\"']", text))
    stale = sorted(n for n in names if n.split(".")[0] in OLD_TOP_LEVEL and n not in FACADES)
    assert not stale, f"{path} imports {stale} by their old top-level names: from {PACKAGE} ..."


def test_the_facades_are_the_seeds_names():
    assert {"main", "network", "agent", "car_racing", "car_racing.__main__"} <= set(FACADES)


@pytest.mark.parametrize("name", FACADES)
def test_the_top_level_files_only_point_into_the_package(name):
    other = {target for target in imports(name) if not target.startswith(PACKAGE)}
    assert not other, f"{name} imports {sorted(other)}: the top-level files import {PACKAGE} only"


def test_no_import_cycle():
    graph = {name: imports(name) for name in project_modules()}

    def visit(name, path):
        assert name not in path, f"import cycle: {' -> '.join(path[path.index(name):] + [name])}"
        for target in graph.get(name, ()):
            visit(target, path + [name])
    for name in graph:
        visit(name, [])


@pytest.mark.parametrize("name", CORE)
def test_no_core_function_is_longer_than_a_screen(name):
    tree = ast.parse(module_path(name).read_text())
    long = [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > LONGEST]
    assert not long, f"{name}: {long}"


def test_every_network_a_report_allows_has_a_builder():
    from dataclasses import fields

    from keras_dqn import q_network
    from keras_dqn.car_racing import PLUGIN
    from keras_dqn.plugin import CORE as CORE_PLUGIN
    for plugin in (CORE_PLUGIN, PLUGIN):
        choices = next(f for f in fields(plugin.config_class) if f.name == "network")
        assert set(choices.metadata["choices"]) <= set(q_network.BUILDERS) | set(plugin.networks)


def test_report_packages_are_found_by_name_only_when_named():
    import subprocess
    import sys
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import main; from keras_dqn import cli; "
            "assert 'keras_dqn.car_racing' not in sys.modules; "
            "from keras_dqn.plugin import find_preset; find_preset('car_racing', main.PLUGINS); "
            "assert 'keras_dqn.car_racing' in sys.modules and 'tensorflow' not in sys.modules")
    result = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_building_the_q_network_needs_only_keras():
    """q_network.py, the model a checkpoint holds, imports Keras and NumPy and nothing of the
    learner (TensorFlow's compiled steps, the replay, the config): a reader or another project
    can build the thesis's network from it alone."""
    tree = ast.parse(module_path(f"{PACKAGE}.q_network").read_text())
    top = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
           for alias in node.names}
    top |= {node.module.split(".")[0] for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom)}
    assert top == {"keras", "numpy"}


def defined_names(module):
    """The names a module defines at its top (and a package's submodules)."""
    path = module_path(module)
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {n.id for t in node.targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    if path.name == "__init__.py":
        names |= {p.stem for p in path.parent.glob("*.py")} | {
            p.name for p in path.parent.iterdir() if (p / "__init__.py").exists()}
    return names


@pytest.mark.parametrize("path", project_files(PACKAGE, "bench", "tests", "docs", "car_racing")
                         + sorted(p.name for p in ROOT.glob("*.py")))
def test_every_name_imported_from_the_package_exists(path):
    """`from keras_dqn.cli import quiet_tensorflow` after the function moved fails only when
    that line runs (a bench, a function-level import): found here instead."""
    missing = []
    for node in ast.walk(ast.parse((ROOT / path).read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and \
                node.module.split(".")[0] == PACKAGE:
            known = defined_names(node.module)
            missing += [f"{node.module}.{a.name}" for a in node.names
                        if a.name != "*" and a.name not in known]
    assert not missing, f"{path} imports {missing}, which do not exist"
