"""Start-up imports: numba without scipy, structlog without rich (hal/imports.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hal.imports import without

REPO = Path(__file__).resolve().parent.parent


def test_without_hides_a_module_inside_the_block_only():
    name = "pneuctl_test_no_such_module_json"
    sys.modules.pop(name, None)
    with without("json"):  # already imported: nothing changes
        import json  # noqa: F401
    with without(name):
        assert sys.modules[name] is None
        with pytest.raises(ImportError):
            __import__(name)
    assert name not in sys.modules


def test_sim_start_up_imports_neither_scipy_nor_rich_and_both_import_afterwards():
    code = ("import sys\n"
            "import pneuctl.experiments.sim, pneuctl.runtime.session, hal.sil\n"
            "print(sorted(m for m in ('scipy', 'rich') if m in sys.modules))\n"
            "import scipy.io, rich.console\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["[]", "ok"]


def test_importing_the_config_schema_imports_no_runtime_and_no_numba():
    """pneuctl.config (the root schema, check-config, the operator's client) stands apart from
    the runtime: no pneuctl.runtime module, and numba not even imported, so no dispatcher is
    built. Then loading a config still works in the same process."""
    code = ("import sys\n"
            "import pneuctl.config\n"
            "print(sorted(m for m in sys.modules if m.startswith('pneuctl.runtime')))\n"
            "print('numba' in sys.modules)\n"
            "cfg = pneuctl.config.load_config('config/sil.yaml')\n"
            "print(cfg.driver, cfg.watchdog.pressure_stuck.enabled)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == ["[]", "False", "sil True"]
