"""What the exit path did for the valves, said as it happened.

On every exit path the loop writes the safe command once more (its last row records it).
That write can fail (the bus is gone, a transmit buffer is full, the device was unplugged),
and a write that returned is no proof either: a bus-off controller transmits nothing. So the
report of a run's end says what is known, from the write and from the driver's own
`confirm_safe` (hal/contract.py): the safe command sent and acknowledged by the device, sent
(the driver cannot tell more), sent but not acknowledged in time, or not sent; and what that
means for the valves: the hardware's own safe state (`Capabilities.hardware_safe_state`: a
CAN valve node's command timeout, a DAQmx watchdog timer) takes them there by itself within
`safe_state_timeout` of the last command it got, or nothing does without the host.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.contract import Capabilities, SafeConfirmation

CONFIRM_TIMEOUT = 0.2  # s the exit path waits for the device to acknowledge the safe command


@dataclass
class SafeState:
    """The exit path's safe command (`u1`, `u2`) and what became of it."""

    u1: float = 0.0
    u2: float = 0.0
    written: bool = False  # the loop's exit path reached its write
    sent: bool = False  # the write returned
    error: str | None = None  # why it did not
    confirmation: SafeConfirmation | None = None  # the driver's account, after a write that returned
    notes: list[str] = field(default_factory=list)  # what else went wrong on the way out (the driver's close)

    @property
    def outcome(self) -> str:
        """acknowledged | sent | unacknowledged | not sent | not reached (the exit path never wrote)."""
        if not self.written:
            return "not reached"
        if not self.sent:
            return "not sent"
        if self.confirmation is None:
            return "sent"
        return self.confirmation.outcome

    def line(self, caps: Capabilities) -> str:
        """One line for the console and the summary: what the valves got, and what follows."""
        cmd = f"{self.u1:.3f}/{self.u2:.3f} V"
        out = self.outcome
        detail = f" ({self.confirmation.detail})" if self.confirmation is not None and self.confirmation.detail \
            else ""
        if out == "acknowledged":
            return f"the safe command {cmd} was sent and acknowledged{detail}"
        if out == "sent":
            return f"the safe command {cmd} was sent (this driver cannot confirm that the device holds it)"
        if out == "not reached":
            return f"the exit path did not write the safe command {cmd}; " + _fallback(caps)
        if out == "unacknowledged":
            head = f"the safe command {cmd} was sent but not acknowledged{detail}"
        elif self.error is not None:
            head = f"the safe command {cmd} could not be sent ({_cut(self.error)})"
        else:
            head = f"the safe command {cmd} was not sent{detail}"
        return head + "; " + _fallback(caps)

    def as_json(self, caps: Capabilities) -> dict:
        return {"outcome": self.outcome, "command": [self.u1, self.u2], "error": self.error,
                "detail": self.confirmation.detail if self.confirmation is not None else None,
                "hardware_safe_state": caps.hardware_safe_state, "safe_state_timeout": caps.safe_state_timeout,
                "text": self.line(caps), "notes": list(self.notes)}


def _fallback(caps: Capabilities) -> str:
    """What takes the valves safe when the host's command may not have arrived."""
    if caps.hardware_safe_state:
        when = f"{caps.safe_state_timeout * 1e3:g} ms " if caps.safe_state_timeout else ""
        return (f"the hardware's own safe state takes the valves there by itself {when}after the last command it "
                f"received")
    return ("nothing takes the valves to the safe state without the host: they hold the last command they got "
            "(shut off the supply)")


def _cut(text: str, n: int = 200) -> str:
    return text if len(text) <= n else text[:n] + "..."
