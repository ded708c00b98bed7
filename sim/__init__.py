"""sim: a simulated Dynamixel Protocol 2.0 bus of virtual X-series servos.

Independent of gimbalctl by design (it must never import it), so that an encoding bug cannot
hide by appearing on both sides of the wire.

Public names: SimClock, WallClock, ServoSpec, SimulatedBus, VirtualServo, FaultInjector.
Transports: ``sim.transport.SimPortHandler`` (in-process dynamixel_sdk PortHandler) and
``sim.pty_server.PtyServer`` (pseudo-terminal; ``python -m sim``).  Behaviour choices where the
e-manual is silent are listed in sim/README.md.
"""

from .bus import DEFAULT_BUS_TOML, ServoSpec, SimulatedBus
from .clock import SimClock, WallClock
from .faults import FaultInjector
from .servo import VirtualServo

__all__ = ["SimClock", "WallClock", "ServoSpec", "SimulatedBus", "VirtualServo", "FaultInjector",
           "DEFAULT_BUS_TOML"]
