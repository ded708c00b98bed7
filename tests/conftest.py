"""Shared fixtures: configurations, a connected simulated gimbal, and a bus over each transport.

* ``gimbal_config``   the shipped config/gimbal.toml (port ``sim://``, wall clock);
* ``virtual_config``  the same on ``sim://?clock=virtual`` (simulated time: tests run in ms);
* ``sim_gimbal``      a connected :class:`gimbalctl.controller.Gimbal` on ``virtual_config``;
* ``pty_sim``         a ``sim.pty_server.PtyServer`` serving a simulated gimbal (wall clock) built from
  ``gimbal_config``: yields ``(device_path, sim_bus)``;
* ``transport_bus``   contract fixture, parametrised over ``sim`` (in-process, virtual clock), ``pty``
  (the plain device path of a PtyServer) and ``hw`` (real hardware on env ``GIMBALCTL_HW_PORT``,
  skipped otherwise): yields a :class:`BusUnderTest` with the opened ServoBus, the sim bus (None on
  hardware) and ``wait(dt_s)`` that lets time pass on the right clock.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import pytest

from gimbalctl.config import GimbalConfig, load_config

REPO = Path(__file__).resolve().parent.parent
GIMBAL_TOML = REPO / "config" / "gimbal.toml"
HW_PORT = os.environ.get("GIMBALCTL_HW_PORT")


@pytest.fixture
def gimbal_config() -> GimbalConfig:
    return load_config(GIMBAL_TOML, env={})


@pytest.fixture
def virtual_config() -> GimbalConfig:
    return load_config(GIMBAL_TOML, port="sim://?clock=virtual", env={})


@pytest.fixture
def sim_gimbal(virtual_config):
    from gimbalctl.controller import Gimbal

    g = Gimbal.connect(virtual_config)
    try:
        yield g
    finally:
        g.close()


def make_sim_bus(config: GimbalConfig, clock=None):
    """A sim.SimulatedBus with one servo per configured axis (id, model, at its zero, config baud): the
    bus ``sim://`` builds (gimbalctl.ports.build_sim_bus), on the wall clock unless ``clock`` is given."""
    import sim
    from gimbalctl.ports import build_sim_bus

    return build_sim_bus(config, clock if clock is not None else sim.WallClock())[0]


@pytest.fixture
def pty_sim(gimbal_config):
    pytest.importorskip("sim.pty_server")
    from sim.pty_server import PtyServer

    bus = make_sim_bus(gimbal_config)
    with PtyServer(bus, baud=gimbal_config.baud) as server:
        yield server.device_path, bus


@dataclass
class BusUnderTest:
    kind: str
    bus: Any                       # gimbalctl.bus.ServoBus, open and configured
    sim_bus: Any | None            # sim.SimulatedBus, or None on hardware
    wait: Callable[[float], None]  # let dt_s pass (simulated or wall)


@pytest.fixture(params=["sim", pytest.param("pty", marks=pytest.mark.pty),
                        pytest.param("hw", marks=pytest.mark.hardware)])
def transport_bus(request, gimbal_config):
    from gimbalctl.bus import ServoBus

    kind = request.param
    if kind == "sim":
        b = ServoBus(gimbal_config, port="sim://?clock=virtual").open()
        clock = b.clock
        try:
            yield BusUnderTest(kind, b, b.sim_bus, clock.advance)
        finally:
            b.close()
    elif kind == "pty":
        pytest.importorskip("sim.pty_server")
        from sim.pty_server import PtyServer

        simbus = make_sim_bus(gimbal_config)
        with PtyServer(simbus, baud=gimbal_config.baud) as server:
            # contract tests check correctness, not latency: a generous packet timeout (200 ms) so a
            # loaded box cannot make them flake (the timeout tests scale their bounds with it)
            b = ServoBus(gimbal_config, port=server.device_path, packet_timeout_ms=200.0).open()
            try:
                yield BusUnderTest(kind, b, simbus, time.sleep)
            finally:
                b.close()
    else:
        if not HW_PORT:
            pytest.skip("real hardware: set GIMBALCTL_HW_PORT=/dev/ttyUSB0 to run")
        b = ServoBus(gimbal_config, port=HW_PORT).open()
        try:
            yield BusUnderTest(kind, b, None, time.sleep)
        finally:
            b.close()
