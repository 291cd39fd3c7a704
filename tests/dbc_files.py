"""The shipped CAN frame database, and copies of it with one edit, for the tests of what a DBC
may say (tests/test_can_config.py, tests/test_io_ranges.py)."""

from __future__ import annotations

from pathlib import Path

DBC = Path(__file__).resolve().parents[1] / "config" / "can" / "pneuctl.dbc"


def edited_dbc(tmp_path: Path, old: str, new: str) -> Path:
    """The shipped DBC with `old` replaced by `new` (which must be there), in tmp_path."""
    text = DBC.read_text()
    assert old in text
    p = tmp_path / "edited.dbc"
    p.write_text(text.replace(old, new))
    return p
