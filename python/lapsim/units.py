"""Unit conversions at the edges: everything inside lapsim is SI.

``G0`` is *standard* gravity, the unit "g" in which loggers record accelerations (exactly
9.80665 m/s^2 by definition). It is not the car's local gravity, which is the vehicle-file
parameter ``Vehicle.gravity`` (a physical input to the model, 9.81 m/s^2 by default).
"""

import math

G0 = 9.80665               # m/s^2 per g (standard gravity, the loggers' unit)
KMH = 3.6                  # km/h per m/s
RPM = 2.0 * math.pi / 60.0  # rad/s per rpm

__all__ = ["G0", "KMH", "RPM"]
