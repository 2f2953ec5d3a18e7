within LapSim.Components;
model GradeResistance "Weight component along the road, m g sin(theta), from the road grade angle"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Mass m "Vehicle mass";
  parameter LapSim.Types.Acceleration g "Gravitational acceleration";
  input Real grade(unit = "rad") "Road grade angle theta, positive uphill";
equation
  f_resist = m * g * sin(grade);
  annotation(Documentation(info="<html><p>Weight component along the road on a grade theta: <pre>F_g = m g sin(theta)</pre></p></html>"));
end GradeResistance;
