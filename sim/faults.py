"""Run-time fault injection for the simulated bus.

Every switch takes effect on the next packet: drop or corrupt status packets, add reply
latency, disconnect / reconnect a servo, raise a hardware error, stall an axis under load.
"""

from __future__ import annotations

__all__ = ["FaultInjector"]


class FaultInjector:
    """Faults of one :class:`sim.bus.SimulatedBus` (``bus.faults``).

    ``id=None`` in :meth:`drop_status` / :meth:`corrupt_crc` means "whichever servo answers
    next".  A fast-read reply (one packet for several servos) counts as a status packet of each
    servo in it.
    """

    def __init__(self, bus) -> None:
        self._bus = bus
        self.latency_s = 0.0
        self._drop: list[list] = []
        self._corrupt: list[list] = []
        self._disconnected: set = set()

    # --- status packets
    def drop_status(self, id: int | None = None, count: int = 1) -> None:
        """Swallow the next ``count`` status packets (of servo ``id``, or of any servo)."""
        if count < 1:
            raise ValueError(f"drop_status: count must be >= 1, got {count!r}")
        self._drop.append([id, int(count)])

    def corrupt_crc(self, id: int | None = None, count: int = 1) -> None:
        """Send the next ``count`` status packets (of ``id`` or any) with a wrong CRC."""
        if count < 1:
            raise ValueError(f"corrupt_crc: count must be >= 1, got {count!r}")
        self._corrupt.append([id, int(count)])

    def set_latency(self, latency_s: float) -> None:
        """Delay every reply by ``latency_s`` seconds of wall time (transports apply it)."""
        latency_s = float(latency_s)
        if latency_s < 0 or latency_s != latency_s:
            raise ValueError(f"set_latency: latency_s must be >= 0, got {latency_s!r}")
        self.latency_s = latency_s

    # --- servos
    def disconnect(self, id: int) -> None:
        """The servo stops hearing and answering the bus (it keeps moving on its own)."""
        self._disconnected.add(self._bus.servo(id))
        self._bus._lcache = None

    def reconnect(self, id: int) -> None:
        """Undo :meth:`disconnect` (look-up by the id the servo had when disconnected)."""
        for s in list(self._disconnected):
            if s.id == id:
                self._disconnected.discard(s)
                self._bus._lcache = None
                return
        raise KeyError(f"reconnect: servo id {id} is not disconnected")

    def is_disconnected(self, servo) -> bool:
        return servo in self._disconnected

    def hardware_error(self, id: int, kind: str) -> None:
        """Raise Hardware Error Status bit ``kind`` now ("overload", "overheating",
        "input_voltage", "electrical_shock", "encoder"); shutdown if the bit is in Shutdown (63)."""
        self._bus.servo(id).hardware_error(kind)

    def stall(self, id: int, stalled: bool = True) -> None:
        """Block the shaft of servo ``id`` (it stops; trying to move raises Overload after
        ``servo.stall_overload_s``, 2 s by default)."""
        self._bus.servo(id).set_stalled(stalled)

    def clear(self) -> None:
        """Remove every pending drop/corrupt request, latency and disconnection."""
        self._drop.clear()
        self._corrupt.clear()
        self._disconnected.clear()
        self._bus._lcache = None
        self.latency_s = 0.0

    # --- used by the bus
    @staticmethod
    def _take(queue: list, ids) -> bool:
        for entry in queue:
            if entry[0] is None or entry[0] in ids:
                entry[1] -= 1
                if entry[1] <= 0:
                    queue.remove(entry)
                return True
        return False

    def filter(self, ids, packet: bytes):
        """Apply drop / corrupt requests to an outgoing status packet (None = dropped)."""
        if self._drop and self._take(self._drop, ids):
            return None
        if self._corrupt and self._take(self._corrupt, ids):
            packet = packet[:-1] + bytes(((packet[-1] ^ 0x5A) or 0x01,))
        return packet
