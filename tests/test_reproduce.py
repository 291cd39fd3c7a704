"""`pneuctl reproduce`: the report's numbers are the metrics of the telemetry it wrote.

One `pneuctl reproduce --quick` (both chains, the contact loss, one sine, the steps, cut
short) runs once per module. Its table is read back from report.md and every number in it
is compared with the metrics recomputed here from the telemetry and events files the runs
left on disk, to the precision the table prints. The README's results block is checked for
the paper's side of the table (its pneuctl numbers need the full runs: `pneuctl reproduce
--readme README.md` writes them).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from hal.configfile import ConfigError
from pneuctl.cli import main
from pneuctl.experiments.reproduce import chains, figures, jobs, report, results
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import compute_metrics
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
PNG = b"\x89PNG\r\n\x1a\n"

# each table row (scenario, first metric name in it) -> the metrics its numbers show, in the
# order printed, with the scale the table applies (mN m, %, ms, mJ); "T_l" is the config's bound
CELL_METRICS = {
    ("contact-loss", "travel_rad"): [("travel_rad", 1), ("travel_deg", 1)],
    ("contact-loss", "time_to_regain_s"): [("time_to_regain_s", 1)],
    ("contact-loss", "settling_time_s"): [("settling_time_s", 1)],
    ("contact-loss", "overshoot_ratio"): [("overshoot_ratio", 100)],
    ("contact-loss", "rho_zero_before_pid_off"): [("tank_min_energy_J", 1e3), ("T_l", 1e3)],
    ("torque-sine-5hz", "amplitude_ratio"): [("amplitude_ratio", 1), ("phase_lag_deg", 1)],
    ("torque-sine-5hz", "residual_rms_Nm"): [("residual_rms_Nm", 1e3), ("tension_ripple_N", 1)],
    ("torque-step", "overshoot_Nm"): [("overshoot_Nm", 1), ("rise_time_s", 1e3)],
}
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def printed_tolerance(text: str) -> float:
    """Half a unit in the last printed digit of `text` (e.g. '0.134' -> 5e-4, '2.7e-17' -> 5e-19)."""
    mant, _, exp = text.partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10.0 ** (-decimals + (int(exp) if exp else 0)) * (1 + 1e-9)


def table_rows(markdown: str) -> dict[tuple[str, str], list[str]]:
    """The results table: (scenario, first `metric` name) -> the row's cells."""
    rows = {}
    scenario = ""
    for line in markdown.splitlines():
        if not line.startswith("| ") or line.startswith("| scenario ") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 6:
            continue  # the runs table
        scenario = cells[0] or scenario
        key = re.search(r"`([^`]+)`", cells[1])
        assert key, line
        rows[(scenario, key.group(1))] = cells
    return rows


@pytest.fixture(scope="session")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    res = CliRunner().invoke(main, ["reproduce", "--quick", "--out", str(out), "--jobs", "2"])
    assert res.exit_code == 0, res.output
    return out, res.output


def recomputed(out: Path, chain: str, scenario: str) -> tuple[dict, dict]:
    """The metrics of one run from its telemetry and events files alone, and its header."""
    d = out / "runs" / chain / scenario
    tel = load(d).cycles()
    events = [json.loads(line) for line in (d / "events.jsonl").read_text().splitlines()]
    ls = chains.load_chain_scenario(chains.SCENARIO_DIR / f"{scenario}.yaml", chains.CHAINS[chain])
    m = compute_metrics(ls, tel, events)
    m["T_l"] = ls.config.controller.tank.lower
    return m, tel.meta


def test_progress_and_report_written(quick):
    out, output = quick
    assert f"reproduce: {2 * len(chains.QUICK)} runs (2 chains)" in output
    assert output.count("simulated in") == 2 * len(chains.QUICK)
    assert (out / "report.md").is_file()
    for chain in chains.CHAINS:
        for name in chains.QUICK:
            assert (out / "runs" / chain / name / "telemetry").is_file()


def test_every_table_number_is_the_metric_of_the_written_telemetry(quick):
    out, _ = quick
    rows = table_rows((out / "report.md").read_text())
    assert set(CELL_METRICS) <= set(rows)
    for col, chain in ((4, "paper"), (5, "shipped")):
        for (scenario, first), keys in CELL_METRICS.items():
            m, _ = recomputed(out, chain, scenario)
            printed = NUMBER.findall(rows[(scenario, first)][col])
            assert len(printed) == len(keys), (scenario, first, rows[(scenario, first)][col])
            for text, (key, scale) in zip(printed, keys):
                assert m[key] is not None, (chain, scenario, key)
                assert abs(float(text) - m[key] * scale) <= printed_tolerance(text), (chain, scenario, key, text,
                                                                                     m[key])
        cell = rows[("contact-loss", "rho_zero_before_pid_off")][col]
        assert cell.startswith("yes" if recomputed(out, chain, "contact-loss")[0]["rho_zero_before_pid_off"]
                               else "no")
        # the passivity row: the largest balance error over the chain's runs
        ms = [recomputed(out, chain, name)[0] for name in chains.QUICK]
        cell = rows[("all", "tank_balance_error_J")][col]
        (text,) = NUMBER.findall(cell)
        assert abs(float(text) - max(m["tank_balance_error_J"] for m in ms)) <= printed_tolerance(text)
        assert cell.endswith("yes") == all(m["tank_min_energy_J"] >= m["T_l"] for m in ms)


def test_the_chains_ran_as_labelled(quick):
    """The telemetry headers say which controller ran: the paper chain with every addition off."""
    out, _ = quick
    for name in chains.QUICK:
        _, paper = recomputed(out, "paper", name)
        _, shipped = recomputed(out, "shipped", name)
        pc, sc = paper["config"]["controller"], shipped["config"]["controller"]
        assert pc["torque_pid"]["derivative_filter"] == 0 and pc["torque_pid"]["reference_filter"] is False
        assert pc["force"]["integral_gain"] == 0 and not pc["force"]["leak_model"] and not pc["force"]["spool_model"]
        assert sc["torque_pid"]["reference_filter"] is True and sc["force"]["spool_model"] is True
        # the scenario's own overrides are kept under the chain's
        assert pc["impedance"]["stiffness"] == sc["impedance"]["stiffness"] == 0.25
    m_paper, _ = recomputed(out, "paper", "torque-sine-5hz")
    m_shipped, _ = recomputed(out, "shipped", "torque-sine-5hz")
    assert m_paper["residual_rms_Nm"] != m_shipped["residual_rms_Nm"]


def test_figures_are_pngs(quick):
    out, _ = quick
    text = (out / "report.md").read_text()
    shown = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert set(shown) == {figures.FIG_TRACKING, figures.FIG_RESPONSE, figures.FIG_LOSS, figures.FIG_STEP}
    for f in shown:
        assert (out / f).read_bytes()[:8] == PNG, f
    words = " ".join(text.split())  # the report's paragraphs are wrapped
    assert "`pneuctl reproduce --quick`: short runs, one frequency, NOT the full results" in words


def test_an_existing_report_is_refused_without_overwrite(quick):
    out, _ = quick
    before = (out / "report.md").read_text()
    res = CliRunner().invoke(main, ["reproduce", "--quick", "--out", str(out)])
    assert res.exit_code == 2
    assert len(res.output.strip().splitlines()) == 1 and "--overwrite" in res.output
    assert (out / "report.md").read_text() == before


def test_readme_needs_the_full_results_and_its_markers(tmp_path):
    res = CliRunner().invoke(main, ["reproduce", "--quick", "--readme", "README.md", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--quick" in res.output
    bare = tmp_path / "README.md"
    bare.write_text("# no markers\n")
    res = CliRunner().invoke(main, ["reproduce", "--readme", str(bare), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()  # refused before running anything


def test_update_readme_replaces_only_the_block(tmp_path):
    p = tmp_path / "README.md"
    p.write_text(f"head\n{report.MARK_BEGIN}\nold table\n{report.MARK_END}\ntail\n")
    report.update_readme(p, "new block\n")
    assert p.read_text() == f"head\n{report.MARK_BEGIN}\nnew block\n{report.MARK_END}\ntail\n"
    report.update_readme(p, "new block\n")
    assert p.read_text() == f"head\n{report.MARK_BEGIN}\nnew block\n{report.MARK_END}\ntail\n"
    p.write_text(f"{report.MARK_END}\n{report.MARK_BEGIN}\n")
    with pytest.raises(ConfigError):
        report.update_readme(p, "x\n")


def test_readme_holds_the_generated_table():
    """The README's results block is the generator's: every row of the full table, with the
    paper's values and sources as the code states them, and a measured cell for both chains."""
    text = (REPO / "README.md").read_text()
    report.check_readme(REPO / "README.md", text)
    block = text.split(report.MARK_BEGIN, 1)[1].split(report.MARK_END, 1)[0]
    assert "--quick" not in block
    rows = table_rows(block)
    expected = [(r.scenario, re.search(r"`([^`]+)`", r.metric).group(1), r.metric, r.paper, r.source)
                for r in results.ROWS]
    assert list(rows) == [(s, k) for s, k, *_ in expected]
    for s, k, metric, paper, source in expected:
        cells = rows[(s, k)]
        assert cells[1:4] == [metric, paper, source]
        assert all(NUMBER.search(c) for c in cells[4:]), cells


def test_load_chain_scenario_merges_and_validates():
    f = chains.SCENARIO_DIR / "torque-sine-2hz.yaml"
    plain = load_scenario(f)
    assert chains.load_chain_scenario(f, {}).config == plain.config
    paper = chains.load_chain_scenario(f, chains.PAPER_CHAIN)
    assert paper.config.controller.force.spool_model is False
    assert paper.config.controller.impedance == plain.config.controller.impedance  # the scenario's own
    assert paper.scenario.overrides["controller"]["impedance"] == plain.scenario.overrides["controller"]["impedance"]
    with pytest.raises(ConfigError):
        chains.load_chain_scenario(f, {"controller": {"force": {"integral_gain": -1.0}}})


def test_a_failing_run_is_one_line_and_no_report(tmp_path, monkeypatch):
    def diverge(job):
        raise RuntimeError("plant diverged at 1.2 s")

    monkeypatch.setattr(jobs, "run_job", diverge)
    res = CliRunner().invoke(main, ["reproduce", "--quick", "--jobs", "1", "--out", str(tmp_path)])
    assert res.exit_code == 1
    last = res.output.strip().splitlines()[-1]
    assert "run paper contact-loss" in last and "plant diverged at 1.2 s" in last and "no report written" in last
    assert not (tmp_path / "report.md").exists()
