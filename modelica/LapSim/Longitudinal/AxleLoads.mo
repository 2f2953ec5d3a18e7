within LapSim.Longitudinal;
model AxleLoads "Front and rear axle loads from the pitch moment balance (textbook Eqs. 4.7-4.8)"
  parameter LapSim.Types.Mass m(min = 0) "Vehicle mass, W = m g";
  parameter LapSim.Types.Acceleration g(min = 0) = 9.81 "Gravitational acceleration";
  parameter LapSim.Types.Length a(min = 0) "Distance from the centre of gravity to the front axle";
  parameter LapSim.Types.Length b(min = 0) "Distance from the centre of gravity to the rear axle";
  parameter LapSim.Types.Length h(min = 0) "Height of the centre of gravity";
  parameter LapSim.Types.Length h_aero(min = 0) = 0 "Height at which the aerodynamic drag acts, h_A";
  input LapSim.Types.Acceleration acceleration "Longitudinal acceleration a_x";
  input LapSim.Types.Force drag_force "Aerodynamic drag D_A";
  input Real grade(unit = "rad") "Road grade angle Theta, positive uphill";
  LapSim.Types.Force front_axle_load "Normal load on the front axle F_zf";
  LapSim.Types.Force rear_axle_load "Normal load on the rear axle F_zr";
equation
  front_axle_load * (a + b) = m * g * b * cos(grade) - drag_force * h_aero - m * acceleration * h - m * g * h * sin(grade);
  rear_axle_load * (a + b) = m * g * a * cos(grade) + drag_force * h_aero + m * acceleration * h + m * g * h * sin(grade);
  annotation(Documentation(info="<html>
<p>Moments about the rear (A) and front (B) contact points, constant pitch, no drawbar force:</p>
<pre>  F_zf L + D_A h_A + (W/g) a_x h + W h sin(Theta) - W b cos(Theta) = 0   (4.7)
  F_zr L - D_A h_A - (W/g) a_x h - W h sin(Theta) - W a cos(Theta) = 0   (4.8)</pre>
<p>with L = a + b. Acceleration moves load to the rear axle in proportion to (a_x/g)(h/L);
braking (a_x &lt; 0) moves it to the front. The loads feed <code>TractionLimit</code> (Eq. 4.21).</p>
</html>"));
end AxleLoads;
