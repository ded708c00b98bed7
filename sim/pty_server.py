"""Pseudo-terminal transport: serve a SimulatedBus on a pty so any program can open it.

The server opens a pty pair, puts it in raw mode, and keeps its own slave fd open for its
whole life (otherwise the master gets EIO whenever the client closes and reopens the port,
which dynamixel-sdk does on every ``setBaudRate``).  ``device_path`` is the slave's name, to
be opened like ``/dev/ttyUSB0``.  A background thread select()s on the master, hands the
bytes to the bus and writes the replies back.

The line baud is read from the slave's termios (what the client configured) unless a fixed
``baud`` is given; servos at another baud do not answer.  The server holds ``bus.lock`` while
it processes a packet; take it to inspect or change servos from another thread.  With ``wire_time=True`` replies are
held back by the Return Delay Time and the byte time at that baud (10 bits per byte).
"""

from __future__ import annotations

import logging
import os
import select
import termios
import threading
import time
import tty

__all__ = ["PtyServer"]

log = logging.getLogger(__name__)

_SPEEDS = {}
for _name in dir(termios):
    if _name.startswith("B") and _name[1:].isdigit():
        _SPEEDS[getattr(termios, _name)] = int(_name[1:])


class PtyServer:
    """``with PtyServer(bus) as srv: PortHandler(srv.device_path) ...``"""

    def __init__(self, bus, baud: int | None = None, *, wire_time: bool = False) -> None:
        self.bus = bus
        self.fixed_baud = baud
        self.wire_time = wire_time
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.device_path = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name="sim-pty", daemon=True)
        self._thread.start()

    def __enter__(self) -> "PtyServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def line_baud(self) -> int:
        """Baud the line runs at: the fixed one, or the client's termios setting."""
        if self.fixed_baud is not None:
            return self.fixed_baud
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return 0
        return _SPEEDS.get(speed, 0)

    def _serve(self) -> None:
        master = self._master
        wake = self._wake_r
        while True:
            try:
                ready, _, _ = select.select([master, wake], [], [])
            except (OSError, ValueError):
                return
            if wake in ready:
                return
            try:
                data = os.read(master, 4096)
            except OSError as e:  # EIO can only happen if our slave fd is gone
                log.debug("pty read failed: %s", e)
                time.sleep(0.001)
                continue
            if not data:
                continue
            t_rx = time.monotonic()
            try:
                baud = self.line_baud()
                with self.bus.lock:
                    replies = self.bus.process_timed(data, baud) if baud else []
            except Exception:  # never let a simulator bug kill the server
                log.exception("simulated bus raised while processing %r", data)
                continue
            if not replies:
                continue
            latency = self.bus.faults.latency_s
            if not self.wire_time and latency <= 0:
                self._write(b"".join(r[1] for r in replies))
                continue
            for offset, pkt in replies:
                due = t_rx + latency + (offset if self.wire_time else 0.0)
                dt = due - time.monotonic()
                if dt > 0:
                    time.sleep(dt)
                self._write(pkt)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                time.sleep(0.0001)
                continue
            except OSError as e:
                log.debug("pty write failed: %s", e)
                return
            view = view[n:]

    def close(self) -> None:
        """Stop serving and release the pty (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
