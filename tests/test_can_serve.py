"""`pneuctl emulate-can` without its command line (hal/can/serve.py): what a config must hold
before anything is opened, and a bus that cannot be opened, each in one line. The nodes
serving a loop in real time are tested as two processes in tests/test_can_processes.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from hal.can.serve import BusUnavailable, Emulation, serve
from hal.configfile import ConfigError
from pneuctl.config import load_tree_and_config

CAN_SIL = str(Path(__file__).resolve().parent.parent / "config" / "can-sil.yaml")


def test_the_config_and_the_command_lines_overrides():
    tree, cfg = load_tree_and_config(CAN_SIL)
    em = Emulation.from_config(cfg, tree, CAN_SIL)
    assert (em.section.interface, em.section.channel) == ("pneuctl-unix", "/tmp/pneuctl-can.sock")
    assert em.layouts.version and em.plant == cfg.plant and em.sil == cfg.sil
    em = Emulation.from_config(cfg, tree, CAN_SIL, interface="socketcan", channel="vcan0")
    assert (em.section.interface, em.section.channel) == ("socketcan", "vcan0")
    assert em.section.bitrate == cfg.can.bitrate  # the rest of the section as the config has it


def test_the_virtual_interface_is_refused_naming_the_file():
    tree, cfg = load_tree_and_config(CAN_SIL)
    with pytest.raises(ConfigError) as e:
        Emulation.from_config(cfg, tree, "my.yaml", interface="virtual")
    assert e.value.lines == ["my.yaml: can.interface: virtual lives inside one process; for two processes use "
                             "pneuctl-unix (a Unix socket) or socketcan (vcan0), or driver: can-emulated for one"]


def test_a_bus_that_cannot_be_opened_is_one_line():
    tree, cfg = load_tree_and_config(CAN_SIL)
    em = Emulation.from_config(cfg, tree, CAN_SIL, interface="socketcan", channel="pneuctl-none0")
    ready = []
    with pytest.raises(BusUnavailable, match=r"^cannot open socketcan:pneuctl-none0 \(.+\)$"):
        serve(em, duration=0.1, priority=0, ready=ready.append)
    assert ready == []  # refused before the nodes were set up
