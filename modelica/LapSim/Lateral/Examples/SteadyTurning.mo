within LapSim.Lateral.Examples;
model SteadyTurning "Example 4.5: step steer of the book's car (8000 N front, 6000 N rear, L = 2.5 m) at 55 mph, to the steady turn"
  parameter LapSim.Types.Force front_axle_load(min = 0) = 8000 "Static load on the front axle";
  parameter LapSim.Types.Force rear_axle_load(min = 0) = 6000 "Static load on the rear axle";
  parameter LapSim.Types.Length wheelbase(min = 0) = 2.5 "Wheelbase L";
  parameter LapSim.Types.Acceleration gravity(min = 0) = 9.81 "Gravitational acceleration (mass = weight / g)";
  parameter Real front_cornering_stiffness(unit = "N/rad", min = 0) = 126050.7149287811
    "Front axle C_alpha,f: 2 x 1100 N/deg, the table's value at 4000 N per tyre";
  parameter Real rear_cornering_stiffness(unit = "N/rad", min = 0) = 103476.17780062667
    "Rear axle C_alpha,r: 2 x 903 N/deg, the table's value at 3000 N per tyre";
  parameter Real yaw_inertia(unit = "kg.m2", min = 0) = 2420
    "Yaw inertia (not given in Ex. 4.5; Ex. 4.6's value; the steady state does not depend on it)";
  parameter LapSim.Types.Velocity speed(min = 0) = 24.56 "Forward speed u (55 mph)";
  parameter Real steering_angle(unit = "rad") = 0.001 "Steer angle applied at t = 0 and held";
  output LapSim.Types.AngularVelocity yaw_rate "Yaw rate r";
  output LapSim.Types.Acceleration lateral_acceleration "Lateral acceleration a_y";
  output Real sideslip(unit = "rad") "Sideslip angle beta";
  LapSim.Lateral.BicycleModel car(m = (front_axle_load + rear_axle_load) / gravity, Iz = yaw_inertia,
    a = wheelbase * rear_axle_load / (front_axle_load + rear_axle_load),
    b = wheelbase * front_axle_load / (front_axle_load + rear_axle_load),
    C_f = front_cornering_stiffness, C_r = rear_cornering_stiffness, u0 = speed, steering = steering_angle);
equation
  yaw_rate = car.r;
  lateral_acceleration = car.a_y;
  sideslip = car.beta;
  annotation(experiment(StartTime = 0, StopTime = 5, Tolerance = 1e-10, Interval = 0.01),
    Documentation(info="<html>
<p>m = (F_zf + F_zr)/g, a = L F_zr/(F_zf + F_zr), b = L F_zf/(F_zf + F_zr) (Eqs. 4.37-4.38).
At the steady state r/delta = u/(L + K_us u^2) = 8.6586 1/s and a_y/delta = 212.7 (m/s2)/rad
(Eqs. 4.40-4.41), with K'_us = F_zf/C_f - F_zr/C_r = 0.3141 deg/g (Eq. 4.39) and
u_char = sqrt(L/K_us) = 66.9 m/s (Eq. 4.33). <code>lapsim textbook</code> interpolates the
book's tyre table at the axle loads and sets the two stiffnesses.</p>
</html>"));
end SteadyTurning;
