"""The import rule between the packages (docs/design.md, "Layout"), checked on the source.

    hal                 -> hal only (drivers know nothing about control)
    pneuctl.control     -> hal, pneuctl.control
    pneuctl.recording   -> hal, pneuctl.recording, pneuctl (the version)
    pneuctl.commands    -> hal, pneuctl.commands, pneuctl.control
    pneuctl.schema      -> hal.contract, hal.configfile, hal.model.params, hal.registry, pneuctl.schema
                           (the runtime's section schemas: no numba, no runtime)
    pneuctl.config      -> hal, pneuctl.control, pneuctl.schema, pneuctl.config (no runtime)
    pneuctl.runtime     -> all of the above, pneuctl.runtime
    pneuctl.experiments -> all of the above, pneuctl.experiments
    pneuctl.operator    -> hal, pneuctl (the version), pneuctl.config, pneuctl.runtime.opsocket, pneuctl.operator
                           (a client never imports the loop)
    pneuctl.cli         -> anything

Imports inside functions count too: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

BASE = {"hal"}
RULES: dict[str, set[str]] = {
    "hal": {"hal"},
    "pneuctl.control": BASE | {"pneuctl.control"},
    "pneuctl.recording": BASE | {"pneuctl.recording", "pneuctl"},
    "pneuctl.commands": BASE | {"pneuctl.commands", "pneuctl.control"},
    "pneuctl.schema": {"hal.contract", "hal.configfile", "hal.model.params", "hal.registry", "pneuctl.schema"},
    "pneuctl.config": BASE | {"pneuctl.control", "pneuctl.schema", "pneuctl.config"},
    "pneuctl.runtime": BASE | {"pneuctl", "pneuctl.control", "pneuctl.recording", "pneuctl.commands",
                               "pneuctl.schema", "pneuctl.config", "pneuctl.runtime"},
    "pneuctl.experiments": BASE | {"pneuctl", "pneuctl.control", "pneuctl.recording", "pneuctl.commands",
                                   "pneuctl.schema", "pneuctl.config", "pneuctl.runtime", "pneuctl.experiments"},
    "pneuctl.operator": BASE | {"pneuctl", "pneuctl.config", "pneuctl.runtime.opsocket", "pneuctl.operator"},
}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def rule_for(mod: str) -> tuple[str, set[str]] | None:
    best = None
    for prefix, allowed in RULES.items():
        if (mod == prefix or mod.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[0])):
            best = (prefix, allowed)
    return best


def first_party_imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return [(n, m) for n, m in out if m.split(".")[0] in ("hal", "pneuctl")]


def allowed(target: str, rule: set[str]) -> bool:
    """`pneuctl` in a rule allows the bare package (its version) only; any other entry its subtree."""
    if target == "pneuctl":
        return "pneuctl" in rule
    return any(target == r or target.startswith(r + ".") for r in rule if r != "pneuctl")


SOURCES = sorted(p for d in ("hal", "pneuctl") for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layering_rule(path):
    mod = module_name(path)
    r = rule_for(mod)
    if r is None:
        return  # pneuctl.cli and pneuctl/__init__: may import anything
    prefix, rule = r
    bad = [f"line {n}: {target}" for n, target in first_party_imports(path) if not allowed(target, rule)]
    assert not bad, f"{mod} ({prefix}) imports outside its layer: {'; '.join(bad)}"


def test_the_rule_catches_a_violation(tmp_path):
    # the checker itself: a control module importing the runtime must be reported
    rule = RULES["pneuctl.control"]
    assert not allowed("pneuctl.runtime.loop", rule)
    assert not allowed("pneuctl", rule)
    assert allowed("pneuctl.control.observer", rule) and allowed("hal.model.params", rule)
    assert not allowed("pneuctl.runtime", RULES["hal"])


def test_the_config_schema_imports_no_runtime():
    assert not allowed("pneuctl.runtime.watchdog", RULES["pneuctl.config"])
    assert not allowed("pneuctl.runtime.plausibility", RULES["pneuctl.schema"])
    assert not allowed("hal.sil.plant", RULES["pneuctl.schema"])  # numba
    assert not allowed("hal.model.jit", RULES["pneuctl.schema"])
    assert allowed("pneuctl.schema.watchdog", RULES["pneuctl.config"])


def test_every_package_has_a_rule():
    pkgs = {module_name(p) for p in SOURCES if p.name == "__init__.py"}
    unruled = sorted(p for p in pkgs if p not in ("pneuctl",) and rule_for(p) is None)
    assert not unruled, f"packages without an import rule: {unruled}"
