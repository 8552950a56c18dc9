"""The package says what its tests need (issue 35, point 5): every third-party module that
python/tests, the examples and the scripts they run, and the huauv package itself import is
provided by python/pyproject.toml's dependencies and its `test` extra, each extra provides
what its part imports, and the test commands install through that extra, not by name, so the
two cannot drift."""

from __future__ import annotations

import ast
import re
import shlex
import sys
from pathlib import Path

import pytest

from conftest import REPO

tomllib = pytest.importorskip("tomllib")  # the standard library's from Python 3.11

#: Modules whose distribution has another name; the longest prefix wins ("ray.rllib" before
#: "ray"). A module not listed is taken to come from the distribution of its own name.
DISTRIBUTION_OF = {
    "stable_baselines3": "stable-baselines3",
    "ray.rllib": "ray[rllib]",
    "rerun": "rerun-sdk",
    "yaml": "pyyaml",
    "PIL": "pillow",
    "sklearn": "scikit-learn",
    "cv2": "opencv-python",
}

#: First-party top-level modules: the package, and the test helpers beside the tests.
FIRST_PARTY = {"huauv", "conftest"}

#: Files that need more than the dependencies, and the extra that must provide it.
EXTRA_OF_FILE = {
    "python/huauv/sb3.py": "sb3",
    "python/huauv/train.py": "ray",
    "python/huauv/team.py": "pettingzoo",
    "examples/sb3_sac.py": "sb3",
    "examples/rllib_ppo.py": "rllib",
}


def canonical(name: str) -> str:
    """PEP 503's normalised distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def parse_requirement(spec: str) -> tuple[str, frozenset[str]]:
    """A PEP 508 requirement's distribution and extras (`ray[rllib]>=2.40` -> ray, {rllib})."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?", spec)
    if m is None:
        raise ValueError(f"not a requirement: {spec!r}")
    extras = frozenset(canonical(e.strip()) for e in (m.group(2) or "").split(",") if e.strip())
    return canonical(m.group(1)), extras


def provided(requirements: list[str]) -> dict[str, frozenset[str]]:
    """Each distribution the requirements install, with the union of the extras asked of it."""
    out: dict[str, frozenset[str]] = {}
    for spec in requirements:
        name, extras = parse_requirement(spec)
        out[name] = out.get(name, frozenset()) | extras
    return out


def _optional(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    """Inside `try: ... except ImportError`: the code runs without the module."""
    child, parent = node, parents.get(node)
    while parent is not None:
        if isinstance(parent, ast.Try) and child in parent.body:
            for handler in parent.handlers:
                names = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
                if any(isinstance(n, ast.Name) and n.id in ("ImportError", "ModuleNotFoundError") for n in names):
                    return True
        child, parent = parent, parents.get(parent)
    return False


def imported_modules(source: str) -> set[str]:
    """The absolute modules a file imports for its code to run (imports under
    `except ImportError` left out), and those it asks for with `pytest.importorskip`."""
    tree = ast.parse(source)
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    modules: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)) and _optional(node, parents):
            continue
        if isinstance(node, ast.Import):
            modules.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules.add(node.module)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "importorskip"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            modules.add(node.args[0].value)
    return modules


def requirement_of(module: str) -> tuple[str, frozenset[str]] | None:
    """The distribution (and extras) a module comes from; None for the standard library and
    first-party modules."""
    top = module.split(".")[0]
    if top in sys.stdlib_module_names or top == "__future__" or top in FIRST_PARTY:
        return None
    parts = module.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in DISTRIBUTION_OF:
            return parse_requirement(DISTRIBUTION_OF[".".join(parts[:i])])
    return canonical(top), frozenset()


def missing(files: dict[str, str], requirements: list[str]) -> list[str]:
    """`file: module (needs dist[extras])` for each import the requirements do not provide."""
    have = provided(requirements)
    out = []
    for path, source in sorted(files.items()):
        for module in sorted(imported_modules(source)):
            need = requirement_of(module)
            if need is None:
                continue
            name, extras = need
            if name not in have or not extras <= have[name]:
                wanted = name + (f"[{','.join(sorted(extras))}]" if extras else "")
                out.append(f"{path}: imports {module} (needs {wanted})")
    return out


def files_the_tests_run(repo: Path) -> dict[str, str]:
    """python/tests, the huauv package, every example (test_examples runs them all) and the
    scripts a test runs (a path `REPO / "scripts" / <name>` in a test)."""
    paths = [*sorted((repo / "python" / "tests").glob("*.py")), *sorted((repo / "python" / "huauv").glob("*.py")),
             *sorted((repo / "examples").glob("*.py"))]
    for test in sorted((repo / "python" / "tests").glob("*.py")):
        for name in re.findall(r'"scripts"\s*/\s*"([\w.-]+\.py)"', test.read_text()):
            paths.append(repo / "scripts" / name)
    return {p.relative_to(repo).as_posix(): p.read_text() for p in dict.fromkeys(paths)}


def pip_installs(script: str) -> list[str]:
    """What each `pip install` in a shell script names (its arguments but the options)."""
    named = []
    for line in script.replace("\\\n", " ").splitlines():
        if "pip" not in line:
            continue
        words = shlex.split(line, comments=True)
        for i, word in enumerate(words[:-1]):
            if word in ("pip", "pip3") or word.endswith("/pip") or (word == "-m" and words[i + 1] == "pip"):
                rest = words[i + 1:] if word != "-m" else words[i + 2:]
                if rest and rest[0] == "install":
                    named += [w for w in rest[1:] if not w.startswith("-")]
                break
    return named


def installs_by_name(script: str, pyproject: dict) -> list[str]:
    """Packages a script pip-installs by name that the package's dependencies or extras
    already name: they belong in the extra, where the tests' own list is."""
    project = pyproject["project"]
    ours = set(provided(project["dependencies"]))
    for requirements in project["optional-dependencies"].values():
        ours |= set(provided(requirements))
    return [w for w in pip_installs(script)
            if not w.startswith((".", "/")) and parse_requirement(w)[0] in ours | {"huauv"}]


def pyproject(repo: Path = REPO) -> dict:
    return tomllib.loads((repo / "python" / "pyproject.toml").read_text())


def test_the_test_extra_provides_every_import_the_tests_need():
    project = pyproject()["project"]
    gaps = missing(files_the_tests_run(REPO), project["dependencies"] + project["optional-dependencies"]["test"])
    assert gaps == [], "add these to python/pyproject.toml's `test` extra (or to DISTRIBUTION_OF):\n" + "\n".join(gaps)


def test_each_extra_provides_what_its_part_imports():
    project = pyproject()["project"]
    files = files_the_tests_run(REPO)
    for path, extra in EXTRA_OF_FILE.items():
        gaps = missing({path: files[path]}, project["dependencies"] + project["optional-dependencies"][extra])
        assert gaps == [], f"the `{extra}` extra: " + "; ".join(gaps)
    # The rest of the package and the plain example need only the dependencies.
    core = {p: s for p, s in files.items()
            if (p.startswith("python/huauv/") or p == "examples/random_agent.py") and p not in EXTRA_OF_FILE}
    assert "python/huauv/env.py" in core
    assert missing(core, project["dependencies"]) == []


def test_the_test_commands_install_through_the_test_extra():
    all_sh = (REPO / "tests" / "all.sh").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    assert "./python[test]" in pip_installs(all_sh), "tests/all.sh must install the package with its test extra"
    assert "bash tests/all.sh" in ci
    for name, script in (("tests/all.sh", all_sh), (".ci/run", ci)):
        assert installs_by_name(script, pyproject()) == [], f"{name} pip-installs by name what the extras name"


# The checks above, shown to fail where they should.

def test_a_test_extra_without_rllib_is_caught():
    project = pyproject()["project"]
    test_extra = project["optional-dependencies"]["test"]
    without_rllib = [r.replace("ray[rllib]", "ray") for r in test_extra]
    assert without_rllib != test_extra
    gaps = missing(files_the_tests_run(REPO), project["dependencies"] + without_rllib)
    assert any("imports ray.rllib" in g and "needs ray[rllib]" in g for g in gaps), gaps
    without_torch = [r for r in test_extra if not r.startswith("torch")]
    assert any("examples/cleanrl_sac_continuous.py: imports torch" in g
               for g in missing(files_the_tests_run(REPO), project["dependencies"] + without_torch))


def test_a_copy_whose_tests_import_an_unlisted_module_fails(tmp_path):
    """A copy of the tree with a test that imports what no extra names."""
    for sub in ("python/tests", "python/huauv", "examples", "scripts"):
        for f in (REPO / sub).glob("*.py"):
            (tmp_path / sub).mkdir(parents=True, exist_ok=True)
            (tmp_path / sub / f.name).write_text(f.read_text())
    (tmp_path / "python" / "tests" / "test_new.py").write_text(
        "import yaml\nfrom rerun import RecordingStream\n\ntry:\n    import tqdm\nexcept ImportError:\n    tqdm = None\n")
    project = pyproject()["project"]
    gaps = missing(files_the_tests_run(tmp_path), project["dependencies"] + project["optional-dependencies"]["test"])
    assert gaps == ["python/tests/test_new.py: imports rerun (needs rerun-sdk)",
                    "python/tests/test_new.py: imports yaml (needs pyyaml)"]


def test_a_ci_script_installing_test_packages_by_name_fails():
    script = ('set -e\npython3 -m pip install --quiet "stable-baselines3>=2.3" "ray[rllib]>=2.40,<3" rerun-sdk==0.36.3\n'
              "pip install ./python\n")
    assert installs_by_name(script, pyproject()) == ["stable-baselines3>=2.3", "ray[rllib]>=2.40,<3"]
    assert pip_installs(script) == ["stable-baselines3>=2.3", "ray[rllib]>=2.40,<3", "rerun-sdk==0.36.3", "./python"]
