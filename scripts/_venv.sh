# Shared by scripts/demo and scripts/test: make .venv and install the project into it, every
# package at the version constraints.txt locks (the numeric stack a result depends on), skipping
# the install when neither pyproject.toml nor constraints.txt has changed since the last one.
# Usage: source scripts/_venv.sh EXTRAS   (EXTRAS: "" or "test")
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-python3}"
if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
    echo "pneuctl needs Python >= 3.11 (set PYTHON=/path/to/python3.11); found: $("$PY" --version 2>&1)" >&2
    exit 2
fi
if [ ! -x .venv/bin/python ]; then
    echo "setting up .venv (once) ..."
    "$PY" -m venv .venv
fi
extras="${1:-}"
spec="."
[ -n "$extras" ] && spec=".[${extras}]"
stamp=".venv/.pneuctl-installed"
# the stamp records what was installed: the project files' hash and the extras; an install
# with the test extras also serves the demo, so alternating demo and test installs nothing
hash="$(cat pyproject.toml constraints.txt | sha256sum | cut -d' ' -f1)-$(ls -d pneuctl hal | tr '\n' '-')"
installed() { [ -f "$stamp" ] && grep -q -- "^$hash ${extras:-}" "$stamp"; }
want="$hash ${extras}"
if ! installed; then
    echo "installing pneuctl${extras:+ with [$extras]} into .venv ..."
    .venv/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e "$spec" 2>&1 \
        | grep -v "is ignored: it is neither a file nor a directory" || true
    .venv/bin/python -c "import pneuctl, hal" || { echo "install failed" >&2; exit 1; }
    # compile the plant's, the control cycle's and the watchdog's numba code now (cached on
    # disk), not inside the first run
    echo "compiling the simulated plant, the control cycle and the watchdog (first time only, ~60 s) ..."
    .venv/bin/python -c "from hal.sil import Plant; from hal.model.params import ModelParams, PlantConfig; Plant(ModelParams.from_config(PlantConfig()))"
    # in one process: the loop's one compiled call links the two compiled in it (code loaded
    # from the cache would be compiled again for it)
    .venv/bin/python -c "from pneuctl.config import load_config; from pneuctl.control.cycle import ControlCycle; from pneuctl.runtime.watchdog import Watchdog; from pneuctl.runtime import step; c = load_config('config/sil.yaml'); step.compiled(Watchdog.from_config(c), ControlCycle.from_config(c))"
    echo "$want" > "$stamp"
fi
