"""gimbalctl: a controller for a pan-tilt-roll gimbal of three Dynamixel X-series servos.

Layers (each imports only the ones below it):
    cli -> controller -> trajectory / lock -> kinematics -> rotation
                      -> bus -> ports -> dynamixel_sdk, pyserial (and sim for ``sim://``)
    config and errors may be imported from anywhere.

Conventions: quaternions are scalar-first ``(w, x, y, z)``, Hamilton product, unit norm,
active rotations, right-handed frames, arrays of shape ``(..., 4)``. Joint angles are
``[pan, tilt, roll]`` in radians with R = Rz(pan) @ Ry(tilt) @ Rx(roll).
"""

__version__ = "0.1.0"
