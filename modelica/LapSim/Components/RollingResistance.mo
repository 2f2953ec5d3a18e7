within LapSim.Components;
model RollingResistance "Rolling resistance F_r = (u0 + u1 v^2) m g (paper Eqs. 10-11), faded out near standstill"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Mass m "Vehicle mass carried by the tyres";
  parameter LapSim.Types.Acceleration g "Gravitational acceleration";
  parameter LapSim.Types.Ratio u0 "Constant rolling resistance coefficient";
  parameter LapSim.Types.RollingCoefficientQuadratic u1 "Speed-squared rolling resistance coefficient";
  parameter LapSim.Types.Velocity v_standstill = 0.01 "Below this speed the force fades linearly to zero, so a stopped car stays stopped";
equation
  assert(v_standstill > 0, "v_standstill must be positive");
  f_resist = (u0 + u1 * port.v ^ 2) * m * g * max(-1, min(1, port.v / v_standstill));
  annotation(Documentation(info="<html><p>Rolling resistance (paper Eqs. 10-11), faded out near standstill: <pre>F_r = (u0 + u1 v^2) m g clamp(v / v_standstill, -1, 1)</pre></p></html>"));
end RollingResistance;
