"""The pneuctl-unix bridge at python-can's boundary: frames between a node side and a host side
in one process, over a Unix socket in the test's directory (no network)."""

from __future__ import annotations

import can
import pytest

from hal.can.bridge import BridgeBusyError, BridgeClosedError


def _pair(tmp_path):
    path = str(tmp_path / "can.sock")
    node = can.Bus(interface="pneuctl-unix", channel=path, serve=True)
    host = can.Bus(interface="pneuctl-unix", channel=path)
    return node, host


def test_frames_pass_both_ways_with_their_fields(tmp_path):
    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=0x123, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                              is_extended_id=False))
        got = node.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == bytes(range(12))
        assert got.is_fd and got.bitrate_switch and not got.is_extended_id
        node.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True))
        back = host.recv(1.0)
        assert back is not None and back.arbitration_id == 0x1ABCDE and back.is_extended_id
        assert bytes(back.data) == b"\x01\x02"
    finally:
        host.shutdown()
        node.shutdown()


def test_frames_sent_before_the_host_closes_all_arrive_even_with_frames_of_the_node_unread(tmp_path):
    # the host's last frames (the safe command of its close) must reach the node, although the
    # host closed with the node's sensor frames still unread, which makes the kernel report a
    # reset to the node before those frames
    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x00", is_extended_id=False))
        assert node.recv(1.0) is not None  # the connection is accepted
        for _ in range(3):
            node.send(can.Message(arbitration_id=2, data=b"\x00", is_extended_id=False))  # never read
        for i in range(5):
            host.send(can.Message(arbitration_id=1, data=bytes([i]), is_extended_id=False))
        host.shutdown()
        got = []
        while (m := node.recv(0.2)) is not None:
            got.append(m.data[0])
        assert got == [0, 1, 2, 3, 4]
        assert node.peer_closed and not node.connected
    finally:
        node.shutdown()


def test_a_node_that_answers_after_the_host_closed_still_reads_every_frame_the_host_sent(tmp_path):
    # a node that lags (after a host stall) reads the first of the host's last frames, answers
    # it and finds the host gone; the frames still queued behind it must arrive all the same
    # (the node used to close the connection at that failed send: `pneuctl emulate-can`
    # counted one command fewer than the host sent, found by tests/test_can_processes.py)
    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x00", is_extended_id=False))
        assert node.recv(1.0) is not None  # the connection is accepted
        for i in range(1, 6):
            host.send(can.Message(arbitration_id=1, data=bytes([i]), is_extended_id=False))
        host.shutdown()
        got = [node.recv(0.2).data[0]]  # type: ignore[union-attr]
        node.send(can.Message(arbitration_id=2, data=b"\x00", is_extended_id=False))  # the host is gone
        assert not node.peer_closed  # frames are still queued: the end of the stream comes after them
        node.send(can.Message(arbitration_id=2, data=b"\x00", is_extended_id=False))  # dropped, no error
        while (m := node.recv(0.2)) is not None:
            got.append(m.data[0])
        assert got == [1, 2, 3, 4, 5]
        assert node.peer_closed and not node.connected
        # the next host connects and is served as usual
        host = can.Bus(interface="pneuctl-unix", channel=str(tmp_path / "can.sock"))
        host.send(can.Message(arbitration_id=1, data=b"\x07", is_extended_id=False))
        m = node.recv(1.0)
        assert m is not None and m.data[0] == 7 and not node.peer_closed
        node.send(can.Message(arbitration_id=2, data=b"\x08", is_extended_id=False))
        back = host.recv(1.0)
        assert back is not None and back.data[0] == 8
        host.shutdown()
    finally:
        node.shutdown()


def test_the_host_side_sees_a_dead_node_as_a_closed_bridge(tmp_path):
    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x00", is_extended_id=False))
        assert node.recv(1.0) is not None
        node.shutdown()
        with pytest.raises(BridgeClosedError, match="closed the connection"):
            host.recv(1.0)
    finally:
        host.shutdown()


def test_a_second_host_is_told_the_node_side_is_busy_and_the_first_is_served_on(tmp_path):
    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x01", is_extended_id=False))
        assert node.recv(1.0) is not None  # the first host is accepted
        second = can.Bus(interface="pneuctl-unix", channel=str(tmp_path / "can.sock"))  # into the backlog
        try:
            assert node.recv(0.2) is None  # the node side turns it away while it waits for frames
            assert node.turned_away == 1
            with pytest.raises(BridgeBusyError, match="busy serving another host"):
                second.recv(1.0)
        finally:
            second.shutdown()
        host.send(can.Message(arbitration_id=1, data=b"\x02", is_extended_id=False))
        m = node.recv(1.0)
        assert m is not None and m.data[0] == 2 and node.connections == 1
        node.send(can.Message(arbitration_id=2, data=b"\x03", is_extended_id=False))
        back = host.recv(1.0)
        assert back is not None and back.data[0] == 3
    finally:
        host.shutdown()
        node.shutdown()


def test_a_malformed_datagram_is_dropped_by_the_node_side_and_refused_by_the_host_side(tmp_path):
    import socket

    node, host = _pair(tmp_path)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x01", is_extended_id=False))
        assert node.recv(1.0) is not None
        host._conn.send(b"\x00\x01\x02")  # type: ignore[attr-defined]  # 3 bytes: no frame
        host.send(can.Message(arbitration_id=1, data=b"\x02", is_extended_id=False))
        m = node.recv(1.0)
        assert m is not None and m.data[0] == 2 and node.malformed == 1
        node._conn.send(b"\x00\x01\x02", socket.MSG_DONTWAIT)  # type: ignore[attr-defined]
        with pytest.raises(can.CanOperationError, match="is no frame"):
            host.recv(1.0)
    finally:
        host.shutdown()
        node.shutdown()


def test_an_empty_channel_is_refused_on_either_side():
    for serve in (True, False):
        with pytest.raises(can.CanInitializationError, match="the channel is empty"):
            can.Bus(interface="pneuctl-unix", channel="", serve=serve)


def test_a_reset_is_refused_once_the_bridge_is_gone(tmp_path):
    from hal.can.config import CanConfig
    from hal.can.driver import CanDriver

    node, host = _pair(tmp_path)
    drv = CanDriver(CanConfig(interface="pneuctl-unix", channel=str(tmp_path / "can.sock")), 4e-4)
    drv.bus = host
    drv._ST_TIMEOUT, drv._ST_FAULT = 2, 3  # the DBC's states, as _compile sets them (no node to configure against)
    try:
        host.send(can.Message(arbitration_id=1, data=b"\x00", is_extended_id=False))
        assert node.recv(1.0) is not None
        node.shutdown()
        with pytest.raises(BridgeClosedError):
            host.recv(1.0)  # the host side sees the end of the stream
        ok, why = drv.clear_fault()
        assert not ok and "the bus is gone" in why
    finally:
        host.shutdown()


def test_a_host_does_not_wait_for_good_on_a_node_side_that_never_accepts(tmp_path):
    # a stopped emulator (SIGSTOP) leaves its listen backlog full: a blocking connect waited there for good
    import socket

    path = str(tmp_path / "can.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(0)
    queued = []
    try:
        while True:  # fill the backlog: the next connect would block
            c = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            c.setblocking(False)
            queued.append(c)
            try:
                c.connect(path)
            except BlockingIOError:
                break
            assert len(queued) < 100
        with pytest.raises(can.CanInitializationError, match="did not accept the connection within 0.3 s"):
            can.Bus(interface="pneuctl-unix", channel=path, connect_timeout=0.3)
    finally:
        for c in queued:
            c.close()
        listener.close()
