"""sim: a simulated Dynamixel Protocol 2.0 bus of virtual X-series servos.

Independent of gimbalctl by design (it must never import it), so that an encoding bug cannot
hide by appearing on both sides of the wire.
"""
