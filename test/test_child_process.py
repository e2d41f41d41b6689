"""Our child processes run the package their parent imported, never one in the working directory."""

import subprocess
import sys

import pytest

from lagrange_dynamics.child_process import PACKAGE_ROOT, module_command


@pytest.fixture
def decoy(tmp_path):
    """A working directory holding a ``lagrange_dynamics`` package of its own (a checkout, or planted)."""
    package = tmp_path / "lagrange_dynamics"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "child_process.py").write_text("print('decoy')\n")
    return tmp_path


def test_a_child_imports_its_parents_package_wherever_it_is_started(decoy):
    done = subprocess.run(module_command("lagrange_dynamics.child_process", "a", "b c"), cwd=decoy,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{PACKAGE_ROOT} ['a', 'b c']"
    # what ``python -m`` (the spawn before) runs from there: the decoy
    plain = subprocess.run([sys.executable, "-m", "lagrange_dynamics.child_process"], cwd=decoy,
                           capture_output=True, text=True, timeout=60)
    assert plain.stdout.strip() == "decoy"


def test_only_this_packages_modules_are_run():
    with pytest.raises(ValueError, match="module: not one of this package's"):
        module_command("os")
