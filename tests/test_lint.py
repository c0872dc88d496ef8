"""The repository passes `ruff check` with the rules in pyproject.toml (skipped where ruff is not installed;
requirements-dev.txt installs it), and every `# noqa` marker names a rule ruff runs here."""
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_check_passes():
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed (python -m pip install -r requirements-dev.txt)")
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


def test_every_noqa_marker_names_a_selected_rule():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    selected = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["ruff"]["lint"]["select"]
    tracked = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    unknown = []
    for name in tracked.stdout.split():
        path = ROOT / name
        if not path.is_file():
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for codes in re.findall(r"#\s*noqa:\s*([A-Z]+[0-9]+(?:\s*,\s*[A-Z]+[0-9]+)*)", line):
                unknown += [f"{name}:{number}: {code}" for code in re.split(r"\s*,\s*", codes)
                            if not any(code.startswith(rule) and code[len(rule):].isdigit() for rule in selected)]
    assert not unknown, "noqa markers for rules ruff does not run here:\n" + "\n".join(unknown)
