"""Who may use the loop's socket: the connecting process's credentials, and the level they give.

    peers      SO_PEERCRED gives the connecting process's pid, uid and gid (the kernel's word,
               not the client's); its supplementary groups are read from /proc/PID/status.
    levels     `command` (the loop's own uid, `command_uids`, `command_gids`) and `observe`
               (`observe_uids`, `observe_gids`: status and watch only); anyone else is refused
               at the connection, with one line saying so.
"""

from __future__ import annotations

import os
import socket
import struct
from dataclasses import dataclass

COMMAND, OBSERVE = "command", "observe"


@dataclass(frozen=True)
class Peer:
    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...] = ()  # supplementary groups, best effort

    def __str__(self) -> str:
        return f"uid {self.uid} gid {self.gid} pid {self.pid}"


def peer_of(sock: socket.socket) -> Peer:
    """The connecting process's credentials, from the kernel (SO_PEERCRED)."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return Peer(pid, uid, gid, _groups(pid))


def _groups(pid: int) -> tuple[int, ...]:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("Groups:"):
                    return tuple(int(g) for g in line.split()[1:])
    except (OSError, ValueError):
        pass
    return ()


def access_level(peer: Peer, op, owner_uid: int | None = None) -> str | None:
    """COMMAND, OBSERVE or None (refused) for a peer under the config's `operator` section.
    The loop's own user may always command; nobody else unless listed."""
    owner = os.geteuid() if owner_uid is None else owner_uid
    gids = {peer.gid, *peer.groups}
    if peer.uid == owner or peer.uid in op.command_uids or gids & set(op.command_gids):
        return COMMAND
    if peer.uid in op.observe_uids or gids & set(op.observe_gids):
        return OBSERVE
    return None


def refused(peer: Peer) -> str:
    """Why a peer without a level is turned away at the connection."""
    return (f"access refused: uid {peer.uid} (gid {peer.gid}) may not use this "
            f"loop (operator.command_uids/gids, observe_uids/gids)")


def observe_only(peer: Peer, text: str) -> str:
    """Why an observer's command (`text`) is refused."""
    return (f"access refused: uid {peer.uid} may only observe (status, watch); "
            f"{text.split()[0]} needs the command level (operator.command_uids/gids)")
