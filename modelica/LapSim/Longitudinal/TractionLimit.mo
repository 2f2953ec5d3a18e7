within LapSim.Longitudinal;
model TractionLimit "Tractive force limited by the friction of the driven axle, with the load transfer of its own thrust (textbook Eqs. 4.7-4.8 with 4.21)"
  // Names differ from the book's symbols so that models using the symbols can bind them (pymoca binds x = x to itself).
  parameter LapSim.Types.Ratio friction_coefficient(min = 0) "Tyre-road friction coefficient mu of the driven axle";
  parameter Real drive_sign(unit = "1", min = -1, max = 1) = 1 "+1: front-wheel drive, -1: rear-wheel drive";
  parameter LapSim.Types.Mass mass(min = 0) "Vehicle mass m, W = m g";
  parameter LapSim.Types.Acceleration gravity(min = 0) = 9.81 "Gravitational acceleration g";
  parameter LapSim.Types.Length cg_to_front_axle(min = 0) "a: centre of gravity to the front axle";
  parameter LapSim.Types.Length cg_to_rear_axle(min = 0) "b: centre of gravity to the rear axle";
  parameter LapSim.Types.Length cg_height(min = 0) "h: height of the centre of gravity";
  parameter LapSim.Types.Length drag_height(min = 0) = 0 "h_A: height at which the aerodynamic drag acts";
  input LapSim.Types.Force demanded_force "Tractive force the powertrain asks of the driven axle";
  input LapSim.Types.Force drag_force "Aerodynamic drag D_A";
  input LapSim.Types.Force rolling_force "Rolling resistance R_x";
  input Real grade(unit = "rad") "Road grade angle Theta, positive uphill";
  LapSim.Types.Force max_force "Largest tractive force the driven axle can carry, mu F_z,driven";
  LapSim.Types.Force force "Tractive force delivered, min(demanded_force, max_force)";
protected
  final parameter LapSim.Types.Length static_arm = (cg_to_rear_axle * (1 + drive_sign) + cg_to_front_axle * (1 - drive_sign)) / 2
    "Lever of the weight on the driven axle: b for the front axle, a for the rear";
equation
  max_force * (cg_to_front_axle + cg_to_rear_axle + drive_sign * friction_coefficient * cg_height)
    = friction_coefficient * (mass * gravity * static_arm * cos(grade) - drive_sign * drag_force * drag_height
      + drive_sign * cg_height * (drag_force + rolling_force));
  force = min(demanded_force, max(0, max_force));
  annotation(Documentation(info="<html>
<p>With m a_x = F_x - D_A - R_x - W sin(Theta) (Eq. 4.4, no brake), the axle loads of
Eqs. 4.7-4.8 become F_zf L = W b cos(Theta) - D_A h_A - h (F_x - D_A - R_x) and
F_zr L = W a cos(Theta) + D_A h_A + h (F_x - D_A - R_x). At the friction limit
F_x = &mu; F_z,driven (Eq. 4.21), so</p>
<pre>  F_x,max (L + s mu h) = mu (W l cos(Theta) - s D_A h_A + s h (D_A + R_x))</pre>
<p>with s = +1, l = b for front-wheel drive and s = -1, l = a for rear-wheel drive. Solving it in
closed form keeps the model free of the algebraic loop (thrust, acceleration, load transfer,
thrust) that the FMU build could not solve through the min(). This is the FMU side of lapsim's
<code>traction_limit</code> effect; F_x = min(F_demanded, F_x,max).</p>
</html>"));
end TractionLimit;
