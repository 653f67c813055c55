"""tools/check_structure.py: it finds what it is for in a made-up tree, and the real tree is clean.

The scan reports functions over 100 lines, files over 500 lines without a ``Long file:`` reason at
their top, and imports of private names across the project's modules (ARCHITECTURE.md, "What may
import what"). CI runs it through this test and as its own step in ``.ci/run``.
"""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "tools" / "check_structure.py"


def _load():
    spec = importlib.util.spec_from_file_location("check_structure", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tree(tmp_path: Path, *, reason: bool) -> Path:
    pkg = tmp_path / "src" / "helixcosim"
    pkg.mkdir(parents=True)
    (tmp_path / "tests").mkdir()
    (pkg / "__init__.py").write_text('"""pkg."""\n')
    body = "\n".join(f"    x{i} = {i}" for i in range(100))
    (pkg / "longfun.py").write_text(f'"""A long function."""\n\n\ndef long_one():\n{body}\n    return 0\n\n'
                                    "def _x():\n    return 1\n")
    top = '"""Long file: made long on purpose.\n\nText."""\n' if reason else '"""Big."""\n'
    (pkg / "big.py").write_text(top + "".join(f"A{i} = {i}\n" for i in range(501)))
    (pkg / "user.py").write_text('"""Uses a private name."""\nfrom helixcosim.longfun import _x\n'
                                 "from numpy import _globals  # not the project's: not reported\n")
    (tmp_path / "tests" / "test_x.py").write_text('"""t."""\nfrom helixcosim.user import _y\n')
    return tmp_path


def test_each_kind_of_finding_is_reported(tmp_path, capsys):
    cs = _load()
    assert cs.main([str(_tree(tmp_path, reason=False))]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4, lines
    assert any("longfun.py:4: function long_one has 102 lines" in s for s in lines)
    assert any(s.startswith(str(Path("src/helixcosim/big.py"))) and "502 lines" in s and "Long file:" in s
               for s in lines)
    assert any("user.py:2: imports the private name _x from helixcosim.longfun" in s for s in lines)
    assert any("test_x.py:2: imports the private name _y from helixcosim.user" in s for s in lines)


def test_a_reason_at_the_top_excuses_a_long_file(tmp_path, capsys):
    cs = _load()
    assert cs.main([str(_tree(tmp_path, reason=True))]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and not any("big.py" in s for s in lines), lines


def test_the_project_tree_is_clean():
    r = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, cwd=ROOT)
    assert (r.returncode, r.stdout) == (0, ""), r.stdout
