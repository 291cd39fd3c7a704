"""Config loading: the shipped files, `extends` merging, origins, and ConfigError lines.

The command-line surface (`pneuctl check-config`) and the one-line error messages of every
error class are in test_cli_check_config.py; this file checks the library API that the
runtime and the SIL plant use: `load_config`, `load_tree`, `Config.model`.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import pytest

from hal.configfile import ConfigError, load_tree
from hal.model.params import ModelParams, PlantConfig
from hal.sil.config import SilConfig
from pneuctl.config import Config, load_config, load_tree_and_config

ROOT = Path(__file__).resolve().parents[1]
JOINT = ROOT / "config" / "joint.yaml"
SIL = ROOT / "config" / "sil.yaml"


def write(directory: Path, name: str, text: str) -> Path:
    p = directory / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(textwrap.dedent(text).lstrip("\n"))
    return p


def error_lines(path) -> list[str]:
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    return ei.value.lines


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    """Run in tmp_path so file names in messages are short and predictable."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


# --- the shipped files ------------------------------------------------------------------


def test_sil_yaml_values():
    cfg = load_config(SIL)
    assert isinstance(cfg, Config)
    assert cfg.driver == "sil"
    assert cfg.name == "sil"
    assert cfg.plant.valve.area_max == 2.083e-6  # c_f A_max 1.666 mm^2 from the datasheet (test_flow.py)
    assert cfg.loop.period == 4e-4
    assert isinstance(cfg.sil, SilConfig)
    assert cfg.sil.step == 1e-5
    assert cfg.sil.seed == 1
    assert cfg.sil.contact.enabled is False
    assert cfg.sil.contact.q_c == pytest.approx(math.radians(-0.57))
    # inherited from joint.yaml, not restated in sil.yaml
    assert cfg.plant.tendon.force_min == 5.0
    assert cfg.plant.tendon.force_max == 34.0
    assert cfg.plant.link.pulley_radius == 0.018
    assert cfg.plant.gas.p_supply == 7.013e5


def test_sil_yaml_model_params():
    P = load_config(SIL).model
    assert isinstance(P, ModelParams)
    assert P.tau_max == pytest.approx(0.522, abs=5e-4)
    assert P.tau_max == pytest.approx(P.r * (P.F_max - P.F_min))
    assert (P.r, P.F_min, P.F_max) == (0.018, 5.0, 34.0)
    assert P.F_pull_max == pytest.approx(39.6, abs=0.05)  # F_max must stay below this
    assert P.F_max < P.F_pull_max
    assert P.A1 == pytest.approx(math.pi * 0.010 ** 2 / 4)
    assert P.A2 == pytest.approx(P.A1 - P.Ar)


def test_sil_yaml_accepts_string_path_and_pathlike():
    assert load_config(str(SIL)) == load_config(SIL)


def test_joint_yaml_is_a_base_file_without_driver():
    lines = error_lines(JOINT)
    assert len(lines) == 1
    assert lines[0].endswith(": driver: required but not given")
    assert "joint.yaml" in lines[0]


def test_joint_yaml_plant_section_is_valid_on_its_own():
    # joint.yaml is complete as a physical description: only `driver` is missing
    tree = load_tree(JOINT)
    plant = PlantConfig.model_validate(tree.data["plant"])
    assert ModelParams.from_config(plant).tau_max == pytest.approx(0.522, abs=5e-4)


def test_schema_defaults_match_joint_yaml(in_tmp):
    # a file that only names the driver gets the same joint as the shipped files
    minimal = load_config(write(in_tmp, "min.yaml", "driver: sil\n"))
    shipped = load_config(SIL)
    assert minimal.plant == shipped.plant
    assert minimal.loop == shipped.loop
    assert minimal.sil == SilConfig()  # filled in for driver: sil


# --- ConfigError ------------------------------------------------------------------------


def test_config_error_carries_one_line_per_problem(in_tmp):
    f = write(in_tmp, "x.yaml", """
        driver: sil
        loop:
          period: -1
        plant:
          valve:
            area_max: 0
        """)
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    e = ei.value
    assert e.lines == [
        "x.yaml: loop.period: must be > 0 (got -1)",
        "x.yaml: plant.valve.area_max: must be > 0 (got 0)",
    ]
    assert str(e) == "\n".join(e.lines)
    assert all("\n" not in line for line in e.lines)


def test_config_error_single_string():
    e = ConfigError("a.yaml: file not found")
    assert e.lines == ["a.yaml: file not found"]
    assert str(e) == "a.yaml: file not found"


# --- merging ----------------------------------------------------------------------------


def test_override_single_nested_key_keeps_the_rest(in_tmp):
    rig = write(in_tmp, "rig.yaml", f"""
        extends: {SIL}
        plant:
          valve:
            area_max: 3.0e-6
        sil:
          contact:
            enabled: true
        """)
    cfg = load_config(rig)
    assert cfg.plant.valve.area_max == 3.0e-6
    # siblings of the overridden key come from the base
    assert cfg.plant.valve.discharge_coefficient == 0.8
    assert cfg.plant.valve.leak_fraction == 0.015
    assert cfg.plant.valve.u_center == 5.0
    # other sections of the base are untouched, through two levels of extends
    assert cfg.plant.tendon.force_max == 34.0
    assert cfg.plant.gas.p_supply == 7.013e5
    assert cfg.loop.period == 4e-4
    assert cfg.driver == "sil"
    assert cfg.name == "sil"
    assert cfg.sil.step == 1e-5
    assert cfg.sil.contact.enabled is True
    assert cfg.sil.contact.angle_deg == -0.57
    assert cfg.sil.contact.stiffness == 50.0
    assert cfg.sil.initial.pretension == 15.0


def test_extends_copied_file_relative_to_the_extending_file(tmp_path, monkeypatch):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "joint.yaml").write_text(JOINT.read_text())
    rig = write(tmp_path, "cfg/rig.yaml", """
        extends: joint.yaml
        driver: sil
        loop:
          period: 5.0e-4
        """)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # `extends` is relative to rig.yaml, not to the cwd
    cfg = load_config(rig)
    assert cfg.loop.period == 5.0e-4
    assert cfg.plant == load_config(SIL).plant


def test_extends_relative_path_into_another_directory(in_tmp):
    write(in_tmp, "bases/joint.yaml", JOINT.read_text())
    rig = write(in_tmp, "rigs/bench1.yaml", """
        extends: ../bases/joint.yaml
        driver: sil
        plant:
          link:
            mass: 0.2
        """)
    cfg = load_config(rig)
    assert cfg.plant.link.mass == 0.2
    assert cfg.plant.link.pulley_radius == 0.018


def test_extends_list_applies_in_order(in_tmp):
    write(in_tmp, "a.yaml", """
        name: from-a
        loop:
          period: 1.0e-3
        plant:
          link:
            mass: 0.3
            inertia: 4.0e-4
        """)
    write(in_tmp, "b.yaml", """
        loop:
          period: 5.0e-4
        plant:
          link:
            mass: 0.2
        """)
    rig = write(in_tmp, "rig.yaml", """
        extends: [a.yaml, b.yaml]
        driver: sil
        plant:
          link:
            com_distance: 0.04
        """)
    cfg = load_config(rig)
    assert cfg.loop.period == 5.0e-4  # b (later) over a
    assert cfg.plant.link.mass == 0.2  # b over a
    assert cfg.plant.link.inertia == 4.0e-4  # only in a: kept
    assert cfg.name == "from-a"  # only in a: kept
    assert cfg.plant.link.com_distance == 0.04  # the file itself over both
    assert cfg.plant.link.pulley_radius == 0.018  # schema default

    # the other order gives the other winner
    write(in_tmp, "rig2.yaml", "extends: [b.yaml, a.yaml]\ndriver: sil\n")
    cfg2 = load_config(in_tmp / "rig2.yaml")
    assert cfg2.loop.period == 1.0e-3
    assert cfg2.plant.link.mass == 0.3


def test_extends_block_list(in_tmp):
    write(in_tmp, "a.yaml", "loop:\n  period: 1.0e-3\n")
    write(in_tmp, "b.yaml", "name: b\n")
    rig = write(in_tmp, "rig.yaml", """
        extends:
          - a.yaml
          - b.yaml
        driver: sil
        """)
    cfg = load_config(rig)
    assert (cfg.loop.period, cfg.name) == (1.0e-3, "b")


def test_own_keys_win_over_every_base_and_chains_nest(in_tmp):
    write(in_tmp, "c.yaml", "loop:\n  period: 1.0e-3\nname: c\n")
    write(in_tmp, "b.yaml", "extends: c.yaml\nloop:\n  period: 8.0e-4\n")
    a = write(in_tmp, "a.yaml", "extends: b.yaml\ndriver: sil\nloop:\n  period: 2.0e-4\n")
    cfg = load_config(a)
    assert cfg.loop.period == 2.0e-4
    assert cfg.name == "c"
    tree, _ = load_tree_and_config(a)
    assert sorted(tree.files) == ["a.yaml", "b.yaml", "c.yaml"]
    assert tree.file == "a.yaml"


def test_lists_replace_rather_than_merge(in_tmp):
    write(in_tmp, "base.yaml", """
        driver: sil
        sil:
          initial:
            spool: [0.5, 0.5]
        """)
    rig = write(in_tmp, "rig.yaml", """
        extends: base.yaml
        sil:
          initial:
            spool: [0.1, -0.1]
        """)
    assert load_config(rig).sil.initial.spool == [0.1, -0.1]


def test_scalar_replaces_base_mapping_and_is_blamed_on_the_extending_file(in_tmp):
    write(in_tmp, "base.yaml", JOINT.read_text())
    rig = write(in_tmp, "rig.yaml", """
        extends: base.yaml
        driver: sil
        plant:
          valve: 5
        """)
    assert error_lines(rig) == ["rig.yaml: plant.valve: must be a mapping of keys (got 5)"]


def test_empty_extends_means_no_base(in_tmp):
    f = write(in_tmp, "x.yaml", "extends:\ndriver: sil\n")
    assert load_config(f).driver == "sil"


def test_exponent_without_dot_is_a_number(in_tmp):
    # YAML 1.1 (PyYAML) reads `2e-5` as text; the schema must still take it as a number,
    # because that is how people write it in a config file
    f = write(in_tmp, "x.yaml", """
        driver: sil
        loop:
          period: 4e-4
        sil:
          step: 2e-5
        """)
    cfg = load_config(f)
    assert cfg.sil.step == 2e-5
    assert cfg.loop.period == 4e-4


def test_config_is_immutable():
    cfg = load_config(SIL)
    import pydantic

    with pytest.raises(pydantic.ValidationError, match="frozen"):
        cfg.loop.period = 1.0  # type: ignore[misc]


# --- origins ----------------------------------------------------------------------------


def _line_of(path: Path, text: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if text in line)


def test_origins_point_at_the_file_and_line_that_gave_the_value(in_tmp):
    base = write(in_tmp, "joint.yaml", JOINT.read_text())
    rig = write(in_tmp, "rig.yaml", """
        extends: joint.yaml
        driver: sil

        plant:
          valve:
            area_max: 3.0e-6
        """)
    tree = load_tree(rig)
    assert tree.origin(("plant", "valve", "area_max")) == ("rig.yaml", 6)
    assert tree.origin(("driver",)) == ("rig.yaml", 2)
    assert tree.origin(("plant", "tendon", "force_max")) == ("joint.yaml", _line_of(base, "force_max:"))
    assert tree.origin(("loop", "period")) == ("joint.yaml", _line_of(base, "period:"))
    # a key that is not written anywhere falls back to its closest written parent
    assert tree.origin(("plant", "valve", "no_such_key")) == ("rig.yaml", 5)
    assert tree.origin(("no_such_section",)) is None
    assert ("extends",) not in tree.origins
    assert "extends" not in tree.data


def test_optional_fields_given_as_null_mean_their_default(in_tmp):
    """`key: null` on a field that may be left out (derived from the sensors) is the same as
    leaving it out, not a crash of its plausibility check (it raised a TypeError)."""
    write(in_tmp, "sil.yaml", SIL.read_text())
    write(in_tmp, "joint.yaml", JOINT.read_text())
    p = write(in_tmp, "null.yaml", """
        extends: sil.yaml
        watchdog:
          sensors: {pressure_resolution: null, pressure_noise: null, encoder_resolution: null, encoder_noise: null}
          encoder_consistency: {tolerance: null}
    """)
    cfg = load_config(p)
    assert cfg.watchdog.sensors.pressure_noise is None
    assert cfg.watchdog.encoder_consistency.tolerance is None


def test_a_dumped_config_validates_again():
    """model_dump -> model_validate round trip (a config written to a recording and read back)."""
    from pneuctl.config import config_model

    cfg = load_config(SIL)
    again = config_model().model_validate(cfg.model_dump())
    assert again == cfg
