"""The shape of the code: the core imports no report package, no module imports itself back
through others, and no core function is longer than a screen."""
import ast

import pytest

from tests.conftest import ROOT

CORE = ["agent", "callbacks", "checkpoint", "cli", "config", "environment", "errors",
        "evaluation", "lanes", "network", "plotting", "preprocessing", "replay_memory",
        "report", "resume", "run_folder", "sum_tree", "training", "video", "augmentation",
        "learner", "numpy_policy"]
REPORTS = ["car_racing"]
PACKAGES = ["sweep"]  # core packages: held to the same rules
SWEEP = ["sweep", "sweep.command", "sweep.plan", "sweep.summary", "sweep.trial"]
LONGEST = 50  # lines of a function, its docstring included


def module_path(name):
    path = ROOT / (name.replace(".", "/") + ".py")
    return path if path.exists() else ROOT / name.replace(".", "/") / "__init__.py"


def project_modules():
    names = list(CORE) + ["main"]
    for package in [*PACKAGES, *REPORTS]:
        names += [f"{package}.{p.stem}" if p.stem != "__init__" else package
                  for p in sorted((ROOT / package).glob("*.py"))]
    return names


def imports(name):
    """Every project module `name` imports, at its top or inside a function."""
    found = set()
    known = set(project_modules()) | set(REPORTS)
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
    assert "car_racing.network" in imports("car_racing")  # imported inside car_cnn()


@pytest.mark.parametrize("name", CORE + SWEEP)
def test_the_core_imports_no_report_package(name):
    reports = {target for target in imports(name) if target.split(".")[0] in REPORTS}
    assert not reports, f"{name} imports {sorted(reports)}"


def test_no_import_cycle():
    graph = {name: imports(name) for name in project_modules()}

    def visit(name, path):
        assert name not in path, f"import cycle: {' -> '.join(path[path.index(name):] + [name])}"
        for target in graph.get(name, ()):
            visit(target, path + [name])
    for name in graph:
        visit(name, [])


@pytest.mark.parametrize("name", CORE + SWEEP)
def test_no_core_function_is_longer_than_a_screen(name):
    tree = ast.parse(module_path(name).read_text())
    long = [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > LONGEST]
    assert not long, f"{name}: {long}"


def test_every_network_a_report_allows_has_a_builder():
    from dataclasses import fields

    import network
    from car_racing import REPORT
    from report import CORE as CORE_REPORT
    for report in (CORE_REPORT, REPORT):
        choices = next(f for f in fields(report.config_class) if f.name == "network")
        assert set(choices.metadata["choices"]) <= set(network.BUILDERS) | set(report.networks)


def test_report_packages_are_found_by_name_only_when_named():
    import subprocess
    import sys
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import main, cli; "
            "assert 'car_racing' not in sys.modules; "
            "from report import find_preset; find_preset('car_racing', main.REPORTS); "
            "assert 'car_racing' in sys.modules and 'tensorflow' not in sys.modules")
    result = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
