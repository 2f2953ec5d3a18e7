within LapSim.Components;
model LoadedRollingResistance "Rolling resistance (u0 + u1 v^2) F_z on the weight plus the aerodynamic downforce"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Mass m "Vehicle mass";
  parameter LapSim.Types.Acceleration g "Gravitational acceleration";
  parameter LapSim.Types.Ratio u0 "Constant rolling resistance coefficient";
  parameter LapSim.Types.RollingCoefficientQuadratic u1 "Speed-squared rolling resistance coefficient";
  parameter LapSim.Types.Velocity v_standstill = 0.01 "Below this speed the force fades linearly to zero";
  input LapSim.Types.Force downforce "Aerodynamic downforce";
  input Real grade(unit = "rad") "Road grade angle";
  LapSim.Types.Force normal_load "Total tyre normal load";
equation
  assert(v_standstill > 0, "v_standstill must be positive");
  normal_load = m * g * cos(grade) + downforce;
  f_resist = (u0 + u1 * port.v ^ 2) * normal_load * max(-1, min(1, port.v / v_standstill));
  annotation(Documentation(info="<html><p>Rolling resistance on the tyre normal load, weight plus downforce, faded out near standstill: <pre>F_z = m g cos(theta) + F_down
F_r = (u0 + u1 v^2) F_z clamp(v / v_standstill, -1, 1)</pre></p></html>"));
end LoadedRollingResistance;
