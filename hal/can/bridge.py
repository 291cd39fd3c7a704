"""`pneuctl-unix`: a python-can interface that carries CAN frames between two processes over a
Unix socket, for the two-terminal rehearsal (`pneuctl emulate-can` + `pneuctl run`) on one
machine without a vcan module.

No network is involved at all: an AF_UNIX SOCK_SEQPACKET socket at the path given as the
channel (reliable, ordered, one datagram per frame, and the peer's death is seen as a closed
connection). The node side (`serve=True`, the emulator) listens and accepts one host at a
time; the host side (the driver) connects. Frames travel as a fixed 16-byte header (timestamp,
id, flags, length) plus up to 64 data bytes; CAN FD, error frames and remote frames pass through.

A second host that connects while the node side serves one is told so: the node side accepts
it, sends one datagram flagged busy and closes it, and the host's next receive raises
`BridgeBusyError` (the kernel accepts a connection into the listen backlog before the node
side ever sees it, so without this the second host would wait for heartbeats that are all
sent to the first, and blame a node that is running).

Registered with python-can through its entry-point group `can.interface` (pyproject.toml), so
`can.Bus(interface="pneuctl-unix", channel="/tmp/pneuctl-can.sock")` works like any interface.
"""

from __future__ import annotations

import os
import select
import socket
import stat
import struct
import time
from typing import Any

import can

_HEADER = struct.Struct("<dIBB2x")  # timestamp, arbitration id, flags, data length
_F_EXT, _F_REMOTE, _F_ERROR, _F_FD, _F_BRS, _F_ESI, _F_BUSY = 1, 2, 4, 8, 16, 32, 128
MAX_DATA = 64


class BridgeClosedError(can.CanOperationError):
    """The other end of the bridge is gone (the host side: the node, i.e. the emulator, died)."""


class BridgeBusyError(BridgeClosedError):
    """The node side serves another host and turned this one away."""


class UnixBridgeBus(can.BusABC):
    """python-can bus over a Unix SOCK_SEQPACKET socket (channel: the socket path)."""

    def __init__(self, channel: Any = "/tmp/pneuctl-can.sock", serve: bool = False, connect_timeout: float = 1.0,
                 **kwargs: Any) -> None:
        if not str(channel or ""):  # Linux would bind an empty path to an abstract name nobody can find
            raise can.CanInitializationError("pneuctl-unix: the channel is empty; give the socket's path")
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"pneuctl-unix {'node side' if serve else 'host side'} at {channel}"
        self.path = str(channel)
        self.serve = serve
        self._buf = bytearray(_HEADER.size + MAX_DATA)
        self._out = bytearray(_HEADER.size + MAX_DATA)
        self._busy = bytearray(_HEADER.size)
        self._conn: socket.socket | None = None
        self._listen: socket.socket | None = None
        self.connections = 0  # accepted so far (node side)
        self.turned_away = 0  # hosts told that the node side is busy (node side)
        self.malformed = 0  # datagrams too short for a frame, dropped (node side: a controller never passes one on)
        self.peer_closed = False  # the last connection was closed by the peer
        # the node side's send found the host gone, but frames the host sent before it closed
        # may still wait in the socket: they are read (and counted) until the end of the
        # stream, and nothing is sent any more on this connection
        self._send_gone = False
        if serve:
            self._listen = _listen(self.path)
        else:
            self._conn = _connect(self.path, connect_timeout)

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def _accept(self, timeout: float | None) -> bool:
        assert self._listen is not None
        r, _, _ = select.select([self._listen], [], [], timeout)
        if not r:
            return False
        conn, _ = self._listen.accept()
        conn.setblocking(False)
        self._conn = conn
        self.connections += 1
        self.peer_closed = False
        self._send_gone = False
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            if self._conn is None:
                if not self.serve:
                    raise BridgeClosedError(f"pneuctl-unix: the node side at {self.path} closed the connection")
                if not self._accept(left):
                    return None, False
                continue
            # while a host is served, a second one that connects is turned away at once; not
            # while the served one is going (its last frames are still read), the next may be it
            watch = [self._conn] if self._listen is None or self._send_gone else [self._conn, self._listen]
            r, _, _ = select.select(watch, [], [], left)
            if not r:
                return None, False
            if self._listen is not None and self._listen in r:
                self._turn_away()
                if self._conn not in r:
                    continue
            try:
                n = self._conn.recv_into(self._buf)
            except BlockingIOError:
                continue
            except ConnectionResetError:
                # Linux reports the reset (the peer closed with frames of ours unread) before
                # the frames the peer sent before closing; reading the error clears it, so read
                # on: those frames come first, then the end of the stream
                continue
            if n and n < _HEADER.size and self.serve:
                self.malformed += 1  # a host's bug must not stop the nodes that keep its valves safe
                continue
            if n == 0:  # the peer closed the connection
                self._close_conn()
                if not self.serve:
                    raise BridgeClosedError(f"pneuctl-unix: the node side at {self.path} closed the connection")
                if end is not None and time.monotonic() >= end:
                    return None, False
                continue
            return _decode(self._buf, n, self.path), False

    def _turn_away(self) -> None:
        assert self._listen is not None
        try:
            conn, _ = self._listen.accept()
        except OSError:  # it gave up already
            return
        try:
            _HEADER.pack_into(self._busy, 0, time.time(), os.getpid(), _F_BUSY, 0)
            conn.send(self._busy, socket.MSG_DONTWAIT)
        except OSError:
            pass
        finally:
            conn.close()
        self.turned_away += 1

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._conn is None or self._send_gone:
            if self.serve:
                return  # no host connected (or it has gone): like a node talking to an empty bus
            raise BridgeClosedError(f"pneuctl-unix: not connected to {self.path}")
        n = _encode(msg, self._out)
        try:
            self._conn.send(memoryview(self._out)[:n], socket.MSG_DONTWAIT)
        except BlockingIOError:
            if timeout:
                _, w, _ = select.select([], [self._conn], [], timeout)
                if w:
                    self._conn.send(memoryview(self._out)[:n], socket.MSG_DONTWAIT)
                    return
            raise can.CanOperationError("pneuctl-unix: transmit buffer full") from None
        except (BrokenPipeError, ConnectionResetError):
            if self.serve:
                # the host closed: its last frames may not have been read yet (a node that lags,
                # e.g. after a host stall, answers one of them and finds the host gone); closing
                # here would drop them, so the connection closes at the end of the stream (recv)
                self._send_gone = True
                return
            self._close_conn()
            raise BridgeClosedError(f"pneuctl-unix: the node side at {self.path} closed the connection") from None

    def _close_conn(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
            self.peer_closed = True

    def shutdown(self) -> None:
        super().shutdown()
        self._close_conn()
        if self._listen is not None:
            self._listen.close()
            self._listen = None
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass


def _listen(path: str) -> socket.socket:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    if st is not None:
        if not stat.S_ISSOCK(st.st_mode):
            raise can.CanInitializationError(f"pneuctl-unix: {path} exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            probe.connect(path)
        except (ConnectionRefusedError, FileNotFoundError):
            os.unlink(path)  # a stale socket left by a node side that died
        else:
            probe.close()
            raise can.CanInitializationError(f"pneuctl-unix: another node side already serves {path}")
        finally:
            probe.close()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.bind(path)
    s.listen(1)
    s.setblocking(False)
    return s


def _connect(path: str, timeout: float) -> socket.socket:
    end = time.monotonic() + timeout
    while True:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # a node side that is stopped (SIGSTOP) leaves a full backlog, where a blocking connect waits for good
        s.settimeout(max(end - time.monotonic(), 0.05))
        try:
            s.connect(path)
        except (ConnectionRefusedError, FileNotFoundError) as e:
            s.close()
            if time.monotonic() >= end:
                raise can.CanInitializationError(f"pneuctl-unix: nothing serves {path} ({e.strerror}); start "
                                                 f"`pneuctl emulate-can` (or the node side) first") from None
            time.sleep(0.02)
            continue
        except (BlockingIOError, TimeoutError):  # a full backlog: EAGAIN at once (Unix sockets), or the timeout
            s.close()
            if time.monotonic() >= end:
                raise can.CanInitializationError(f"pneuctl-unix: {path} did not accept the connection within "
                                                 f"{timeout:g} s (its node side is stopped or does not serve)"
                                                 ) from None
            time.sleep(0.02)
            continue
        except OSError as e:  # not a socket, no permission, a path too long
            s.close()
            raise can.CanInitializationError(f"pneuctl-unix: cannot connect to {path} ({e.strerror or e})") from None
        s.setblocking(False)
        return s


def _encode(msg: can.Message, out: bytearray) -> int:
    data = msg.data
    n = len(data)
    if n > MAX_DATA:
        raise can.CanOperationError(f"pneuctl-unix: {n} data bytes, at most {MAX_DATA}")
    flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_REMOTE if msg.is_remote_frame else 0)
             | (_F_ERROR if msg.is_error_frame else 0) | (_F_FD if msg.is_fd else 0)
             | (_F_BRS if msg.bitrate_switch else 0) | (_F_ESI if msg.error_state_indicator else 0))
    _HEADER.pack_into(out, 0, time.time(), msg.arbitration_id, flags, n)
    out[_HEADER.size:_HEADER.size + n] = data
    return _HEADER.size + n


def _decode(buf: bytearray, n: int, path: str) -> can.Message:
    if n < _HEADER.size:
        raise can.CanOperationError(f"pneuctl-unix: a {n}-byte datagram on {path} is no frame")
    ts, aid, flags, length = _HEADER.unpack_from(buf)
    if flags & _F_BUSY:
        raise BridgeBusyError(f"pneuctl-unix: the node side at {path} (pid {aid}) is busy serving another host; "
                              f"it serves one at a time (stop the other run, or give this one its own emulator and "
                              f"socket)")
    return can.Message(timestamp=ts, arbitration_id=aid, is_extended_id=bool(flags & _F_EXT),
                       is_remote_frame=bool(flags & _F_REMOTE), is_error_frame=bool(flags & _F_ERROR),
                       is_fd=bool(flags & _F_FD), bitrate_switch=bool(flags & _F_BRS),
                       error_state_indicator=bool(flags & _F_ESI), channel=path,
                       data=buf[_HEADER.size:_HEADER.size + length], dlc=length, is_rx=True)
