"""Transport addresses end to end: the autopilot's ground link over a serial device (a pty
pair standing in for a telemetry radio on the Pi's UART), over a real TCP client link
(`tcpout:` used to become UDP), and the start-up refusals of what cannot work."""

import os
import select
import socket
import subprocess
import threading
import time
import tty

from mav import arm, command, mavlink, param_value, recv
from sitl import BIN

from pymavlink import mavutil


def autopilot_fails(*args, timeout=10):
    """Runs `autopilot --hal sim ARGS` with no simulator; returns its error output."""
    out = subprocess.run([str(BIN / "autopilot"), "--hal", "sim", "--params", "/tmp/xport-never.toml", *args],
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode != 0, out
    return out.stderr


def test_unsupported_schemes_and_missing_devices_are_refused_at_start():
    t0 = time.time()
    err = autopilot_fails("--gcs", "serial:/dev/ttyNOPE0:57600")
    assert "serial device /dev/ttyNOPE0 does not exist" in err, err
    assert "gcs link" in err, err
    assert time.time() - t0 < 5, "refused at once, not after the simulator timeout"
    err = autopilot_fails("--gcs", "ws:127.0.0.1:80")
    assert 'scheme "ws"' in err and "serial:PATH:BAUD" in err and "tcpout:HOST:PORT" in err, err
    err = autopilot_fails("--gcs", "192.168.1.10:14550")
    assert "no scheme" in err and "udpout:192.168.1.10:14550" in err, err
    err = autopilot_fails("--gcs", "serial:/dev/ttyAMA0:fast")
    assert 'baud rate "fast"' in err, err
    err = autopilot_fails("--sim", "udpin:127.0.0.1:4560")
    assert "--sim" in err and "udpin" in err and "tcpout:HOST:PORT" in err, err
    err = autopilot_fails("--gcs", "tcpout:127.0.0.1:5760", "--gcs-bind", "udpin:0.0.0.0:18570")
    assert "--gcs-bind" in err and "only to udpout:/udpbcast:" in err, err


def test_gcs_refuses_what_is_not_a_link():
    for address, says in [("file:/tmp/x.tlog", 'scheme "file"'), ("127.0.0.1:14550", "no scheme"),
                          ("serial:/dev/ttyNOPE0:57600", "serial device /dev/ttyNOPE0 does not exist")]:
        out = subprocess.run([str(BIN / "gcs"), "--connect", address, "status", "--wait", "1"],
                             capture_output=True, text=True, timeout=10)
        assert out.returncode == 2 and says in out.stderr, (address, out.stderr)


class PtyWire:
    """Two pty pairs joined master to master: a null-modem cable between two serial
    device paths, so both ends open a real tty (termios, baud) as they would a UART."""

    def __init__(self):
        self.a_master, self.a_slave = os.openpty()
        self.b_master, self.b_slave = os.openpty()
        for fd in (self.a_slave, self.b_slave):
            tty.setraw(fd)
        self.a_path, self.b_path = os.ttyname(self.a_slave), os.ttyname(self.b_slave)
        self.bytes = {"a->b": 0, "b->a": 0}
        self.first_byte_time = None
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        pairs = {self.a_master: (self.b_master, "a->b"), self.b_master: (self.a_master, "b->a")}
        while not self.stop:
            ready, _, _ = select.select(list(pairs), [], [], 0.1)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue  # the other end has not opened its tty yet
                dest, name = pairs[fd]
                if self.first_byte_time is None:
                    self.first_byte_time = time.time()
                os.write(dest, data)
                self.bytes[name] += len(data)

    def close(self):
        self.stop = True
        self.thread.join(timeout=2)
        for fd in (self.a_master, self.a_slave, self.b_master, self.b_slave):
            os.close(fd)


def test_pymavlink_flies_the_autopilot_over_a_serial_link(sitl):
    wire = PtyWire()
    try:
        s = sitl(speedup="5", extra=[f"--autopilot-arg=--gcs=serial:{wire.a_path}:57600"])
        m = mavutil.mavlink_connection(wire.b_path, baud=57600, source_system=255, source_component=190)
        hb = m.wait_heartbeat(timeout=30)
        assert hb is not None, s.log_text()
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        m.target_system, m.target_component = 1, 1
        # Requests and answers both ways over the tty.
        assert param_value(m, "RC_LOSS_T").param_value > 0
        arm(m)
        flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # Heartbeats queued on the tty before the arm may still be in the way: wait for one.
        recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & flag)
        result, _ = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & flag)
        elapsed = time.time() - wire.first_byte_time
        print(f"serial bytes: vehicle->client {wire.bytes['a->b']} in {elapsed:.1f} s "
              f"({wire.bytes['a->b'] / elapsed:.0f} B/s), client->vehicle {wire.bytes['b->a']}")
        assert wire.bytes["b->a"] > 0 and wire.bytes["a->b"] > 1000
        m.close()
    finally:
        wire.close()


def test_gcs_binary_over_a_serial_link(sitl):
    wire = PtyWire()
    try:
        sitl(speedup="5", extra=[f"--autopilot-arg=--gcs=serial:{wire.a_path}:57600"])
        out = subprocess.run([str(BIN / "gcs"), "--connect", f"serial:{wire.b_path}:57600", "status", "--json",
                              "--wait", "30"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, (out.stdout, out.stderr)
        assert '"armed":false' in out.stdout.replace(" ", ""), out.stdout
    finally:
        wire.close()


def test_tcpin_and_udpbcast_links():
    from sitl import Sitl
    s = Sitl(speedup="5", extra=["--autopilot-arg=--gcs=tcpin:127.0.0.1:5791",
                                 "--autopilot-arg=--api=udpbcast:127.255.255.255:14541"])
    try:
        deadline = time.time() + 20
        while True:
            try:
                m = mavutil.mavlink_connection("tcp:127.0.0.1:5791", source_system=255, source_component=190)
                break
            except OSError:
                assert time.time() < deadline, s.log_text()
                time.sleep(0.3)
        assert m.wait_heartbeat(timeout=20) is not None, s.log_text()
        m.target_system, m.target_component = 1, 1
        assert param_value(m, "RC_LOSS_T").param_value > 0
        m.close()
        b = mavutil.mavlink_connection("udpin:0.0.0.0:14541", source_system=255, source_component=190)
        hb = b.wait_heartbeat(timeout=20)
        assert hb is not None and hb.get_srcSystem() == 1, s.log_text()
        b.close()
    finally:
        s.stop()


def test_tcpout_link_is_tcp_and_reconnects():
    """The vehicle dials a TCP ground station (the old bug: tcpout: became UDP)."""
    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 5790))
    listener.listen(1)
    listener.settimeout(30)
    from sitl import Sitl
    s = Sitl(speedup="5", extra=["--autopilot-arg=--gcs=tcpout:127.0.0.1:5790"])
    try:
        for round_ in range(2):
            conn, _ = listener.accept()
            conn.settimeout(10)
            parser = mavlink.MAVLink(None)
            got = None
            deadline = time.time() + 10
            while got is None and time.time() < deadline:
                for msg in parser.parse_buffer(conn.recv(4096)) or []:
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                        got = msg
                        break
            assert got is not None, f"no heartbeat over TCP (round {round_}); log:\n{s.log_text()}"
            # The ground station goes away; the vehicle dials again by itself.
            conn.close()
    finally:
        s.stop()
        listener.close()
