within LapSim.Components;
model Brake "Brake commanded as a longitudinal force, faded out near standstill"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Velocity v_standstill = 0.01 "Below this speed the force fades linearly to zero";
  input LapSim.Types.Force commanded_force "Commanded brake force at the tyres, >= 0";
equation
  assert(v_standstill > 0, "v_standstill must be positive");
  f_resist = max(0, commanded_force) * max(-1, min(1, port.v / v_standstill));
  annotation(Documentation(info="<html><p>Brake commanded as a force at the tyres, faded out linearly below v_standstill so that a stopped car stays stopped: <pre>F_b = max(0, F_cmd) clamp(v / v_standstill, -1, 1)</pre></p></html>"));
end Brake;
