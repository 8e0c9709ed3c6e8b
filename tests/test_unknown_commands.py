"""Commands outside common.xml, sent by pymavlink over UDP, get COMMAND_ACK
MAV_RESULT_UNSUPPORTED with their own id (the vehicle reads the id from the raw frame)."""

import random
import struct

from mav import connect, mavlink


def send_command_long_raw(m, command_id, confirmation=0):
    """A COMMAND_LONG with any 16-bit command id, packed by hand (pymavlink's encoder
    accepts it; the vehicle's dialect does not know it)."""
    msg = mavlink.MAVLink_command_long_message(1, 1, command_id, confirmation, 0, 0, 0, 0, 0, 0, 0)
    m.mav.send(msg)


def ack_for(m, command_id, timeout=1.0):
    for _ in range(3):
        send_command_long_raw(m, command_id)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout,
                           condition=f"COMMAND_ACK.command=={command_id}")
        if ack is not None:
            return ack
    return None


def test_unknown_command_ids_are_unsupported(sitl):
    sitl(speedup="2")
    m = connect()
    known = set(mavlink.enums["MAV_CMD"].keys())
    rng = random.Random(14)
    unknown = [i for i in rng.sample(range(65536), 400) if i not in known][:40]
    assert len(unknown) >= 30, unknown
    for cid in [31999, 42424] + unknown:
        ack = ack_for(m, cid)
        assert ack is not None, f"no COMMAND_ACK for {cid}"
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED, (cid, ack)
        assert (ack.target_system, ack.target_component) == (255, 190), ack
    print(f"{2 + len(unknown)} unknown ids answered UNSUPPORTED")
