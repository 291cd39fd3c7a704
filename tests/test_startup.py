"""The command line's start-up without the garbage collector (pneuctl/system/startup.py)."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest

from pneuctl.config import load_config
from pneuctl.runtime.session import Session
from pneuctl.system import startup

SIL = Path(__file__).resolve().parent.parent / "config" / "sil.yaml"


@pytest.fixture(autouse=True)
def _collector_restored(monkeypatch):
    monkeypatch.setattr(startup, "process_entry", True)  # as in a `pneuctl` process
    yield
    startup.release()
    gc.unfreeze()
    gc.enable()


def test_no_hold_when_the_command_line_is_called_from_python(monkeypatch):
    """`main([...])` called from Python (tests, a notebook): its caller's objects are never frozen."""
    monkeypatch.setattr(startup, "process_entry", False)
    gc.unfreeze()
    startup.hold()
    assert gc.isenabled()
    Session.open(load_config(SIL), realtime=False).close()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_session_ends_the_hold_with_the_start_up_frozen_and_the_collector_on():
    gc.unfreeze()
    startup.hold()
    assert not gc.isenabled()
    session = Session.open(load_config(SIL), realtime=False)
    try:
        assert gc.isenabled() and gc.get_freeze_count() > 0
        session.run(50)  # the run itself collects as usual
    finally:
        session.close()
    assert gc.isenabled()


def test_without_a_hold_a_session_leaves_the_collector_alone():
    gc.unfreeze()
    Session.open(load_config(SIL), realtime=False).close()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_release_ends_a_hold_no_session_ended():
    gc.unfreeze()
    startup.hold()
    startup.release()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    startup.started()  # nothing held any more: no freeze
    assert gc.get_freeze_count() == 0
