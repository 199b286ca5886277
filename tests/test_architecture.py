"""The layering of docs/ARCHITECTURE.md holds in the code.

Imports are read from every module's syntax tree (function-level imports included, which a
run-time check of sys.modules would miss when they are lazy), then checked against who may
import whom. The labeler is also imported for real in a fresh interpreter, to show it loads
without the simulator, the policies, eval or torch.
"""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autospatial_common", "autospatial_sim", "labeler", "policy", "eval", "apps", "scenes")
# What each package may import of the others (the application layer may import everything).
ALLOWED = {
    "autospatial_common": set(),
    "scenes": set(),
    "labeler": {"autospatial_common"},
    "autospatial_sim": {"autospatial_common", "scenes"},
    "policy": {"autospatial_common", "labeler"},
    "eval": {"autospatial_common", "autospatial_sim", "labeler", "policy"},
    "apps": set(PACKAGES),
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


def test_every_package_imports_only_the_layers_below_it():
    wrong = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for other in _imports(path) - ALLOWED[package] - {package}:
                wrong.append(f"{path.relative_to(ROOT)} imports {other}")
    assert wrong == []


def test_the_checker_sees_a_forbidden_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from policy import make_policy\n    import eval.runner\n")
    assert _imports(bad) == {"policy", "eval"}


def test_env_step_is_called_only_from_the_rollout_loop():
    callers = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "step"
                        and isinstance(node.func.value, ast.Name) and node.func.value.id == "env"):
                    callers.append(str(path.relative_to(ROOT)))
    assert sorted(set(callers)) == ["autospatial_sim/rollout.py"]


def test_one_point_segment_distance():
    defined = [str(p.relative_to(ROOT)) for package in PACKAGES for p in (ROOT / package).rglob("*.py")
               if "def point_segment_distance" in p.read_text(encoding="utf-8")]
    assert defined == ["autospatial_common/geometry.py"]


def test_labeler_loads_without_the_simulator_policies_eval_or_torch():
    modules = ["labeler.cli", "labeler.pipeline", "labeler.tools", "labeler.sources.coda", "labeler.sources.eth_ucy",
               "labeler.annotations", "labeler.grounding", "labeler.vqa"]
    code = ("import sys, importlib\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('autospatial_sim', 'policy', 'eval', 'apps', 'torch', 'gymnasium', 'pybullet'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
