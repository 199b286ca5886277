"""The labeler stays independent of the simulator, the policies and eval (docs/ARCHITECTURE.md)."""
import subprocess
import sys

MODULES = ["labeler.cli", "labeler.pipeline", "labeler.tools", "labeler.sources.coda", "labeler.sources.eth_ucy",
           "labeler.annotations", "labeler.grounding"]


def test_labeler_imports_no_other_package():
    code = ("import sys, importlib\n"
            f"for m in {MODULES!r}: importlib.import_module(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('autospatial_sim', 'policy', 'eval', 'torch'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
