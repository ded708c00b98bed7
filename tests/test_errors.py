"""The exception tree users catch, and the CLI exit code each class maps to."""

from __future__ import annotations

import pytest

from gimbalctl import errors as e
from gimbalctl.cli import exit_code_for


@pytest.mark.parametrize("exc, builtin, code", [
    (e.ConfigError("x"), ValueError, 3),
    (e.TrajectoryFileError("x"), ValueError, 3),
    (e.ServoModelMismatch("x"), ValueError, 3),       # the configuration is wrong, not the bus
    (e.UnreachableError("x"), ValueError, 6),
    (e.GimbalLockRefused("x"), Exception, 7),
    (e.PortOpenError("x"), OSError, 4),
    (e.CommTimeoutError("x"), TimeoutError, 4),
    (e.CorruptPacketError("x"), OSError, 4),
    (e.ServoHardwareError("x", axis="tilt"), Exception, 5),
    (e.TrackingError("x"), Exception, 5),
    (e.StallError("x"), Exception, 5),
])
def test_error_classes_are_builtins_too_and_have_distinct_exit_codes(exc, builtin, code):
    assert isinstance(exc, e.GimbalError) and isinstance(exc, builtin)
    assert exit_code_for(exc)[0] == code


def test_model_mismatch_is_not_a_communication_error():
    assert not isinstance(e.ServoModelMismatch("x"), e.CommError)


def test_fault_errors_name_the_axis():
    err = e.ServoHardwareError("overload", axis="tilt", servo_id=2, status=0x20, bits=("overload",))
    assert (err.axis, err.servo_id, err.status, err.bits) == ("tilt", 2, 0x20, ("overload",))
