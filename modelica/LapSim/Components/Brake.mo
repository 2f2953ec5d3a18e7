within LapSim.Components;
model Brake "Brake commanded as a longitudinal force, faded out near standstill"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Velocity v_standstill = 0.01 "Below this speed the force fades linearly to zero";
  input LapSim.Types.Force brake_force "Commanded brake force at the tyres, >= 0";
equation
  f_resist = max(0, brake_force) * max(-1, min(1, port.v / v_standstill));
end Brake;
