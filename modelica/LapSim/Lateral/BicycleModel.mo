within LapSim.Lateral;
model BicycleModel "Two-DOF linear bicycle model with the road-relative lateral position and yaw angle (textbook Eq. 4.50)"
  parameter LapSim.Types.Mass m(min = 0) "Vehicle mass";
  parameter Real Iz(unit = "kg.m2", min = 0) "Yaw moment of inertia";
  parameter LapSim.Types.Length a(min = 0) "Distance from the centre of gravity to the front axle";
  parameter LapSim.Types.Length b(min = 0) "Distance from the centre of gravity to the rear axle";
  parameter Real C_f(unit = "N/rad", min = 0) "Cornering stiffness of the front axle (both tyres)";
  parameter Real C_r(unit = "N/rad", min = 0) "Cornering stiffness of the rear axle (both tyres)";
  parameter LapSim.Types.Velocity u0(min = 0) "Constant forward speed";
  input Real steering(unit = "rad") "Front-wheel steer angle delta";
  LapSim.Types.Length y(start = 0, fixed = true) "Lateral position relative to the road";
  LapSim.Types.Velocity v(start = 0, fixed = true) "Lateral velocity of the centre of gravity";
  Real psi(unit = "rad", start = 0, fixed = true) "Yaw angle relative to the road";
  LapSim.Types.AngularVelocity r(start = 0, fixed = true) "Yaw rate";
  Real beta(unit = "rad") "Sideslip angle v/u0";
  Real alpha_f(unit = "rad") "Front slip angle";
  Real alpha_r(unit = "rad") "Rear slip angle";
  LapSim.Types.Force F_yf "Front axle lateral force";
  LapSim.Types.Force F_yr "Rear axle lateral force";
  LapSim.Types.Acceleration a_y "Lateral acceleration dv/dt + u0 r";
equation
  alpha_f = steering - (v + a * r) / u0;
  alpha_r = -(v - b * r) / u0;
  F_yf = C_f * alpha_f;
  F_yr = C_r * alpha_r;
  m * (der(v) + u0 * r) = F_yf + F_yr;
  Iz * der(r) = a * F_yf - b * F_yr;
  der(y) = v + u0 * psi;
  der(psi) = r;
  a_y = der(v) + u0 * r;
  beta = v / u0;
  annotation(Documentation(info="<html>
<p>Newton's law in y and about z (Eqs. 4.45-4.46) with linear axles (Eq. 4.25):</p>
<pre>  m (dv/dt + u0 r) = F_yf + F_yr,      Iz dr/dt = a F_yf - b F_yr
  F_yf = C_f (delta - (v + a r)/u0),  F_yr = C_r (b r - v)/u0
  dy/dt = v + u0 psi,                 dpsi/dt = r                      (4.50)</pre>
<p>In a steady turn it gives delta = L/R + K_us a_y with
K_us = m b/(L C_f) - m a/(L C_r) (Eq. 4.32), the lateral-acceleration gain
G_a = u0^2/(L + K_us u0^2) (Eq. 4.35) and the yaw-rate gain G_r = u0/(L + K_us u0^2) (Eq. 4.36).</p>
</html>"));
end BicycleModel;
