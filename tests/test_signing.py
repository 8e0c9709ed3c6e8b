"""MAVLink 2 signing end to end: the key set with `autopilot signing setup` or MAVProxy's
`signing setup` (over a link marked secure), pymavlink and MAVProxy flying with it, and
what must be refused: an unsigned arm, a replayed signed arm, a wrong key, SETUP_SIGNING
on an insecure link. "Stays disarmed" is checked from a second, signed client."""

import hashlib
import os
import re
import stat
import subprocess
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from mav import command, mavlink, recv, wait_armable
from sitl import BIN

VENV_BIN = Path(__file__).resolve().parent.parent / ".venv" / "bin"
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
PASSPHRASE = "quadpilot-e2e"


def key_of(passphrase):
    return hashlib.sha256(passphrase.encode()).digest()


def setup_key(path, passphrase=PASSPHRASE):
    out = subprocess.run([str(BIN / "autopilot"), "signing", "setup", "--key-file", str(path),
                          "--passphrase", passphrase], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0, out.stderr
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    return key_of(passphrase)


def stored(path):
    text = Path(path).read_text()
    return (bytes.fromhex(re.search(r'key = "([0-9a-f]{64})"', text).group(1)),
            int(re.search(r"timestamp = (\d+)", text).group(1)))


def client(address, key=None):
    """A pymavlink client; with `key`, it signs and checks (set after the first heartbeat,
    which a client without the vehicle's key could not otherwise read)."""
    m = mavutil.mavlink_connection(address, source_system=255, source_component=190)
    hb = m.wait_heartbeat(timeout=30)
    assert hb is not None, f"no heartbeat on {address}"
    m.target_system, m.target_component = 1, 1
    if key is not None:
        m.setup_signing(key, sign_outgoing=True)
    return m


def arms_and_disarms(proxy, observer):
    """MAVProxy `proxy` arms and disarms the vehicle, as `observer` sees it."""
    proxy.send("arm throttle")
    recv(observer, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & ARMED)
    proxy.send("disarm")
    recv(observer, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & ARMED)


def stays_disarmed(observer, seconds=2.0):
    """Every vehicle heartbeat for `seconds` says disarmed."""
    deadline = time.time() + seconds
    seen = 0
    while time.time() < deadline:
        # Heartbeats come at 1 Hz of wall time; a loaded machine may delay a few.
        hb = recv(observer, "HEARTBEAT", 6, cond=lambda h: h.get_srcComponent() == 1)
        assert not hb.base_mode & ARMED, "the vehicle armed"
        seen += 1
    assert seen >= 1


def collect_texts(m):
    """Every STATUSTEXT `m` receives from now on, whatever recv call is reading."""
    texts = []
    m.message_hooks.append(lambda _, msg: texts.append(msg.text) if msg.get_type() == "STATUSTEXT" else None)
    return texts


def wait_text(m, texts, predicate, timeout=8):
    deadline = time.time() + timeout
    while time.time() < deadline:
        hits = [t for t in texts if predicate(t)]
        if hits:
            return hits[-1]
        m.recv_match(blocking=True, timeout=0.2)
    raise AssertionError(f"no such STATUSTEXT in {timeout} s; saw {texts[-10:]}")


def sign_rej(m, at_least, timeout=5):
    """The vehicle's refusal counter (NAMED_VALUE_INT SIGN_REJ) once it reaches `at_least`."""
    msg = recv(m, "NAMED_VALUE_INT", timeout, cond=lambda v: v.name == "SIGN_REJ" and v.value >= at_least)
    return msg.value


def arm_frame(m):
    """A signed COMMAND_LONG arm, as bytes (packing signs it with the connection's key)."""
    msg = m.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return msg.pack(m.mav)


def test_pymavlink_signed_flies_and_unsigned_replayed_and_wrong_key_are_refused(sitl):
    d = Path(tempfile.mkdtemp(prefix="signing-"))
    key_file = d / "signing.toml"
    key = setup_key(key_file)
    assert stored(key_file)[0] == key, "the key file holds SHA-256 of the passphrase (MAVProxy's)"
    s = sitl(speedup="5", extra=[f"--autopilot-arg=--signing-key={key_file}"])
    gcs = client("udpin:0.0.0.0:14550", key)
    texts = collect_texts(gcs)
    hb = recv(gcs, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    assert hb._signed, "the vehicle signs what it sends"
    wait_armable(gcs)

    # An unsigned client on the API port: its arm is dropped (no ACK), counted and told.
    plain = client("udpin:0.0.0.0:14540")
    before = sign_rej(gcs, 0)
    plain.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert plain.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is None
    stays_disarmed(gcs)
    assert sign_rej(gcs, before + 1) >= before + 1
    wait_text(gcs, texts, lambda t: t.startswith("Signing refused") and "unsigned COMMAND_LONG from 255" in t)

    # A wrong key: refused as a bad signature.
    plain.close()
    intruder = client("udpin:0.0.0.0:14540", key_of("not the key"))
    before = sign_rej(gcs, 0)
    intruder.write(arm_frame(intruder))
    stays_disarmed(gcs)
    assert sign_rej(gcs, before + 1) >= before + 1
    wait_text(gcs, texts, lambda t: t.startswith("Signing refused") and "bad sig COMMAND_LONG from 255" in t)

    # A signed arm is obeyed; the same frame replayed after a disarm is not.
    frame = arm_frame(gcs)
    gcs.write(frame)
    ack = recv(gcs, "COMMAND_ACK", 5, cond=lambda a: a.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    recv(gcs, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & ARMED)
    result, _ = command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    recv(gcs, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & ARMED)
    before = sign_rej(gcs, 0)
    gcs.write(frame)
    stays_disarmed(gcs)
    assert sign_rej(gcs, before + 1) >= before + 1
    wait_text(gcs, texts, lambda t: t.startswith("Signing refused") and "replayed COMMAND_LONG from 255" in t)

    # Timestamps persist: the key file is rewritten while running (every 10 s, one period
    # ahead), so after the process is killed it still bounds what the vehicle used, and a
    # restart signs after it.
    time.sleep(11)
    recv(gcs, "HEARTBEAT", 3, cond=lambda h: h.get_srcComponent() == 1)
    used = max(t for (link, sysid, comp), t in gcs.mav.signing.stream_timestamps.items() if sysid == 1)
    s.stop()
    _, saved = stored(key_file)
    print(f"last vehicle timestamp seen {used}, stored {saved}")
    assert saved >= used
    for c in (gcs, intruder):
        c.close()
    sitl(speedup="5", extra=[f"--autopilot-arg=--signing-key={key_file}"])
    again = client("udpin:0.0.0.0:14550", key)
    first = recv(again, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    assert first._signed
    restarted = min(t for (link, sysid, comp), t in again.mav.signing.stream_timestamps.items() if sysid == 1)
    assert restarted > used, (restarted, used)
    again.close()


def test_mavproxy_signing_setup_over_a_secure_link_and_signing_key(sitl):
    d = Path(tempfile.mkdtemp(prefix="signing-mp-"))
    key_file = d / "signing.toml"
    sitl(speedup="1", extra=[f"--autopilot-arg=--signing-key={key_file}", "--autopilot-arg=--secure-link=gcs"])
    # SETUP_SIGNING on the API link (not marked secure) is refused and changes nothing.
    api = client("udpin:0.0.0.0:14540")
    texts = collect_texts(api)
    api.mav.setup_signing_send(1, 1, list(key_of("sneaky")), 0)
    wait_text(api, texts, lambda t: t == "SETUP_SIGNING refused: api link not secure")
    assert not key_file.exists()
    wait_armable(api)

    watch = None
    first = MavProxy()
    try:
        first.wait_for(r"Received \d+ parameters|online system 1", 30)
        first.send(f"signing setup {PASSPHRASE}")
        first.wait_for("Setup signing key")
        deadline = time.time() + 10
        while not key_file.exists():
            assert time.time() < deadline, first.output()[-3000:]
            time.sleep(0.2)
        assert stored(key_file)[0] == key_of(PASSPHRASE)
        assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
        # A second client with the key set locally (pymavlink) watches.
        api.close()
        watch = client("udpin:0.0.0.0:14540", key_of(PASSPHRASE))
        hb = recv(watch, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and h._signed)
        assert not hb.base_mode & ARMED
        arms_and_disarms(first, watch)
    finally:
        first.stop()
    # A fresh MAVProxy without the key cannot arm; after `signing key` (local only) it can.
    second = MavProxy()
    try:
        second.wait_for(r"Detected vehicle 1:1|online system 1", 30)
        second.send("arm throttle")
        stays_disarmed(watch, 3)
        second.send(f"signing key {PASSPHRASE}")
        second.wait_for("Setup signing key")
        arms_and_disarms(second, watch)
    finally:
        second.stop()
        watch.close()


class MavProxy:
    """MAVProxy on the ground-station port, driven through its standard input."""

    def __init__(self):
        self.state = tempfile.mkdtemp(prefix="mavproxy-")
        self.out = open(Path(self.state) / "out.txt", "w")
        self.proc = subprocess.Popen(
            [str(VENV_BIN / "mavproxy.py"), "--master=udpin:0.0.0.0:14550", "--state-basedir", self.state,
             "--target-system=1", "--target-component=1", "--source-system=255",
             "--default-modules=cmdlong,param,mode,arm,misc,signing"],
            stdin=subprocess.PIPE, stdout=self.out, stderr=subprocess.STDOUT, text=True, cwd=self.state,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "MAVLINK20": "1"})

    def send(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def output(self):
        self.out.flush()
        return (Path(self.state) / "out.txt").read_text()

    def wait_for(self, pattern, timeout=20):
        deadline = time.time() + timeout
        while not re.search(pattern, self.output()):
            assert time.time() < deadline, self.output()[-3000:]
            time.sleep(0.2)

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.out.close()


def test_signing_setup_cli_refuses_bad_input():
    d = Path(tempfile.mkdtemp(prefix="signing-cli-"))
    out = subprocess.run([str(BIN / "autopilot"), "signing", "setup", "--key-file", str(d / "k.toml")],
                         capture_output=True, text=True, timeout=10)
    assert out.returncode != 0 and "--passphrase" in out.stderr, out.stderr
    out = subprocess.run([str(BIN / "autopilot"), "signing", "setup", "--key-file", str(d / "k.toml"), "--random"],
                         capture_output=True, text=True, timeout=10)
    assert out.returncode == 0, out.stderr
    printed = re.search(r"key \(give it to the ground station\): ([0-9a-f]{64})", out.stdout).group(1)
    key, ts = stored(d / "k.toml")
    assert key.hex() == printed
    # A new key never restarts the timestamp behind the old one's.
    (d / "k.toml").write_text((d / "k.toml").read_text().replace(f"timestamp = {ts}", "timestamp = 99999999999999"))
    subprocess.run([str(BIN / "autopilot"), "signing", "setup", "--key-file", str(d / "k.toml"), "--passphrase", "x"],
                   check=True, capture_output=True, timeout=10)
    assert stored(d / "k.toml")[1] > 99999999999999
    # A key file that is not one is a clear error at start-up, naming the file.
    (d / "bad.toml").write_text('key = "1234"\n')
    out = subprocess.run([str(BIN / "autopilot"), "--hal", "sim", "--signing-key", str(d / "bad.toml"),
                          "--params", str(d / "p.toml")], capture_output=True, text=True, timeout=10)
    assert out.returncode != 0 and "bad.toml" in out.stderr and "64 hex digits" in out.stderr, out.stderr


def test_gcs_signing_key_arms_and_an_unsigned_gcs_is_refused(sitl):
    d = Path(tempfile.mkdtemp(prefix="signing-gcs-"))
    key_file = d / "signing.toml"
    key = setup_key(key_file)
    sitl(speedup="5", extra=[f"--autopilot-arg=--signing-key={key_file}"])
    watch = client("udpin:0.0.0.0:14540", key)
    wait_armable(watch)
    gcs = str(BIN / "gcs")
    # Without the key the gcs hears the (signed) heartbeats but its arm is refused.
    out = subprocess.run([gcs, "arm", "--wait", "10"], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0, out
    stays_disarmed(watch)
    # With it, the arm is obeyed.
    out = subprocess.run([gcs, "--signing-key", str(key_file), "arm", "--wait", "10"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, (out.stdout, out.stderr)
    recv(watch, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & ARMED)
    out = subprocess.run([gcs, "--signing-key", str(key_file), "disarm"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, (out.stdout, out.stderr)
    recv(watch, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & ARMED)
    # A gcs with another key reads nothing from the vehicle: no vehicle, and says why.
    other = d / "other.toml"
    setup_key(other, "another passphrase")
    out = subprocess.run([gcs, "--signing-key", str(other), "status", "--wait", "3"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0, (out.stdout, out.stderr)
    watch.close()
