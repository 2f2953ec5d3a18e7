within LapSim.Components;
model PointMass "Chassis as a point mass on the racing line: m a = sum of forces (paper Eq. 2)"
  parameter LapSim.Types.Mass m "Vehicle mass with driver";
  LapSim.Interfaces.TranslationalPort port "All longitudinal forces act here";
  LapSim.Types.Velocity v "Forward speed";
  LapSim.Types.Length s "Distance travelled along the line";
  LapSim.Types.Acceleration a "Forward acceleration";
equation
  port.v = v;
  der(s) = v;
  der(v) = a;
  m * a = port.f;
end PointMass;
