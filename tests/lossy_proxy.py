"""A UDP fault proxy between a ground station and the SITL vehicle.

The vehicle pushes its GCS link to 127.0.0.1:14550 (PX4's layout) and answers whoever
writes to its port 18570. The proxy takes the vehicle's place for the client: it binds
14550 towards the vehicle and forwards to the client's port, and forwards what the
client sends back to the vehicle. In each direction it drops `drop` of the datagrams,
duplicates `dup` and holds back `reorder` of them until the next one has gone (a swap).
"""

import random
import select
import socket
import threading


class LossyProxy:
    def __init__(self, client_port, vehicle_port=18570, listen_port=14550, proxy_port=14651,
                 drop=0.30, dup=0.05, reorder=0.05, seed=1):
        self.rng = random.Random(seed)
        self.drop, self.dup, self.reorder = drop, dup, reorder
        self.vehicle_addr = ("127.0.0.1", vehicle_port)
        self.client_addr = ("127.0.0.1", client_port)
        # Towards the vehicle: it pushes here, and we write to it from here.
        self.vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vside.bind(("127.0.0.1", listen_port))
        # Towards the client: we send from here and the client answers here.
        self.cside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cside.bind(("127.0.0.1", proxy_port))
        self.held = {"up": None, "down": None}
        self.stats = {d: {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "out": 0}
                      for d in ("up", "down")}
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, direction, data):
        sock, addr = (self.vside, self.vehicle_addr) if direction == "up" else (self.cside, self.client_addr)
        try:
            sock.sendto(data, addr)
            self.stats[direction]["out"] += 1
        except OSError:
            pass

    def _forward(self, direction, data):
        st = self.stats[direction]
        st["in"] += 1
        if self.rng.random() < self.drop:
            st["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.dup else 1
        st["duplicated"] += copies - 1
        held = self.held[direction]
        if held is None and self.rng.random() < self.reorder:
            # Hold this one back; it goes out after the next datagram.
            self.held[direction] = data
            st["reordered"] += 1
            return
        for _ in range(copies):
            self._send(direction, data)
        if held is not None:
            self.held[direction] = None
            self._send(direction, held)

    def _run(self):
        while self.running:
            ready, _, _ = select.select([self.vside, self.cside], [], [], 0.1)
            for s in ready:
                try:
                    data, _ = s.recvfrom(65536)
                except OSError:
                    continue
                self._forward("down" if s is self.vside else "up", data)

    def loss_fraction(self, direction):
        st = self.stats[direction]
        return st["dropped"] / max(st["in"], 1)

    def close(self):
        self.running = False
        self.thread.join(timeout=2)
        self.vside.close()
        self.cside.close()
