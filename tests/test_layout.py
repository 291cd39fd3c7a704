"""The rooms of the code and the import rule between them (docs/design.md, "Layout and the
import rule"), checked on the source.

    hal                     -> hal only (drivers know nothing about control)
    pneuctl.control         -> hal, pneuctl.control                    (the control chain, its record)
    pneuctl.recording       -> hal, pneuctl.recording, pneuctl (the version)      (telemetry, events)
    pneuctl.commands        -> hal, pneuctl.commands, pneuctl.control  (the command vocabulary)
    pneuctl.schema          -> hal.contract, hal.configfile, hal.model.params, hal.registry, pneuctl.schema
                               (the runtime's section schemas: no numba, no runtime)
    pneuctl.config          -> hal, pneuctl.control, pneuctl.schema, pneuctl.config (no runtime)
    pneuctl.system          -> pneuctl.schema, pneuctl.system          (the machine: real time, start-up)
    pneuctl.runtime         -> all of the above, pneuctl.runtime       (the loop core: loop, step,
                                                                        watchdog, session, commands)
    pneuctl.runtime.run     -> as pneuctl.runtime, and pneuctl.operator.endpoint and
                               pneuctl.operator.server.process (`pneuctl run` starts the server)
    pneuctl.diagnostics     -> hal, pneuctl.schema, pneuctl.config, pneuctl.system, pneuctl.runtime.clock,
                               pneuctl.diagnostics                     (`pneuctl doctor`)
    pneuctl.experiments     -> all of the above, pneuctl.experiments   (scenarios, sim, metrics, figures)
    pneuctl.operator.server -> hal, pneuctl (the version), pneuctl.control, pneuctl.recording, pneuctl.commands,
                               pneuctl.schema, pneuctl.config, pneuctl.runtime, pneuctl.operator.endpoint,
                               pneuctl.operator.server (the server's process may import the loop's code)
    pneuctl.operator        -> hal, pneuctl (the version), pneuctl.config, pneuctl.operator but not
                               pneuctl.operator.server (a client imports neither the loop nor its server)
    pneuctl.cli             -> anything

Imports inside functions count too: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

BASE = {"hal"}
BELOW_RUNTIME = {"pneuctl", "pneuctl.control", "pneuctl.recording", "pneuctl.commands", "pneuctl.schema",
                 "pneuctl.config", "pneuctl.system"}
RULES: dict[str, set[str]] = {
    "hal": {"hal"},
    "pneuctl.control": BASE | {"pneuctl.control"},
    "pneuctl.recording": BASE | {"pneuctl.recording", "pneuctl"},
    "pneuctl.commands": BASE | {"pneuctl.commands", "pneuctl.control"},
    "pneuctl.schema": {"hal.contract", "hal.configfile", "hal.model.params", "hal.registry", "pneuctl.schema"},
    "pneuctl.config": BASE | {"pneuctl.control", "pneuctl.schema", "pneuctl.config"},
    "pneuctl.system": {"pneuctl.schema", "pneuctl.system"},
    "pneuctl.runtime": BASE | BELOW_RUNTIME | {"pneuctl.runtime"},
    "pneuctl.runtime.run": BASE | BELOW_RUNTIME | {"pneuctl.runtime", "pneuctl.operator.endpoint",
                                                   "pneuctl.operator.server.process"},
    "pneuctl.diagnostics": BASE | {"pneuctl.schema", "pneuctl.config", "pneuctl.system", "pneuctl.runtime.clock",
                                   "pneuctl.diagnostics"},
    "pneuctl.experiments": BASE | BELOW_RUNTIME | {"pneuctl.runtime", "pneuctl.experiments"},
    "pneuctl.operator.server": BASE | BELOW_RUNTIME | {"pneuctl.runtime", "pneuctl.operator.endpoint",
                                                       "pneuctl.operator.server"},
    "pneuctl.operator": BASE | {"pneuctl", "pneuctl.config", "pneuctl.operator"},
}
# subtrees a layer may not import although an entry of its rule covers them
EXCEPT: dict[str, set[str]] = {
    "pneuctl.operator": {"pneuctl.operator.server"},
}
# the rooms of the runtime as they were before they got rooms of their own: a module there is
# back in the wrong room
NOT_IN_RUNTIME = ("operator", "oplink", "opsocket", "realtime", "doctor", "judged_step")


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
            # `from package import module` depends on that module, not only on the package
            out += [(node.lineno, _submodule(node.module, a.name)) for a in node.names]
    return [(n, m) for n, m in out if m.split(".")[0] in ("hal", "pneuctl")]


def _submodule(module: str, name: str) -> str:
    path = ROOT.joinpath(*module.split("."), name)
    return f"{module}.{name}" if path.with_suffix(".py").is_file() or (path / "__init__.py").is_file() else module


def _within(target: str, entries: set[str]) -> bool:
    return any(target == r or target.startswith(r + ".") for r in entries)


def allowed(target: str, rule: set[str], excepted: set[str] = frozenset()) -> bool:
    """`pneuctl` in a rule allows the bare package (its version) only; any other entry its
    subtree, but for the subtrees `excepted`."""
    if target == "pneuctl":
        return "pneuctl" in rule
    return _within(target, rule - {"pneuctl"}) and not _within(target, excepted)


SOURCES = sorted(p for d in ("hal", "pneuctl") for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layering_rule(path):
    mod = module_name(path)
    r = rule_for(mod)
    if r is None:
        return  # pneuctl.cli and pneuctl/__init__: may import anything
    prefix, rule = r
    bad = [f"line {n}: {target}" for n, target in first_party_imports(path)
           if not allowed(target, rule, EXCEPT.get(prefix, set()))]
    assert not bad, f"{mod} ({prefix}) imports outside its layer: {'; '.join(bad)}"


def test_the_rule_catches_a_violation(tmp_path):
    # the checker itself: a control module importing the runtime must be reported
    rule = RULES["pneuctl.control"]
    assert not allowed("pneuctl.runtime.loop", rule)
    assert not allowed("pneuctl", rule)
    assert allowed("pneuctl.control.observer", rule) and allowed("hal.model.params", rule)
    assert not allowed("pneuctl.runtime", RULES["hal"])
    # a client may import what it shares with the server, never the server nor the loop
    client = RULES["pneuctl.operator"], EXCEPT["pneuctl.operator"]
    assert allowed("pneuctl.operator.endpoint", *client)
    assert not allowed("pneuctl.operator.server", *client)
    assert not allowed("pneuctl.operator.server.link", *client)
    assert not allowed("pneuctl.runtime.loop", *client)
    assert rule_for("pneuctl.operator.client")[0] == "pneuctl.operator"
    assert rule_for("pneuctl.operator.server.link")[0] == "pneuctl.operator.server"
    assert allowed("pneuctl.runtime.command_port", RULES["pneuctl.operator.server"])


def test_an_import_of_a_module_from_its_package_counts_as_that_module(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from pneuctl.operator import server\nfrom pneuctl.operator.server import link, not_a_module\n")
    assert [m for _, m in first_party_imports(f)] == ["pneuctl.operator.server", "pneuctl.operator.server.link",
                                                     "pneuctl.operator.server"]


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


def test_the_loop_core_holds_only_the_loop():
    """The operator server, the machine's set-up and the diagnostics have rooms of their own."""
    runtime = {p.stem for p in (ROOT / "pneuctl" / "runtime").glob("*.py")}
    assert not runtime & set(NOT_IN_RUNTIME), sorted(runtime & set(NOT_IN_RUNTIME))
    for room in ("system", "diagnostics", "operator/server", "schema"):
        assert (ROOT / "pneuctl" / room / "__init__.py").exists(), room
