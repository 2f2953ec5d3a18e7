within LapSim.Components;
model RollingResistance "Rolling resistance F_r = (u0 + u1 v^2) m g (paper Eqs. 10-11), faded out near standstill"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Mass m "Vehicle mass carried by the tyres";
  parameter LapSim.Types.Acceleration g "Gravitational acceleration";
  parameter LapSim.Types.Ratio u0 "Constant rolling resistance coefficient";
  parameter LapSim.Types.RollingCoefficientQuadratic u1 "Speed-squared rolling resistance coefficient";
  parameter LapSim.Types.Velocity v_standstill = 0.01 "Below this speed the force fades linearly to zero, so a stopped car stays stopped";
equation
  f_resist = (u0 + u1 * port.v ^ 2) * m * g * max(-1, min(1, port.v / v_standstill));
end RollingResistance;
