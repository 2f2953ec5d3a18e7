within LapSim.Components;
model PointMass "Chassis as a point mass on the racing line: m a = sum of forces (paper Eq. 2)"
  parameter LapSim.Types.Mass m "Vehicle mass with driver";
  LapSim.Interfaces.TranslationalPort port "All longitudinal forces act here";
  LapSim.Types.Velocity v "Forward speed";
  LapSim.Types.Length s "Distance travelled along the line";
  LapSim.Types.Acceleration a "Forward acceleration";
equation
  assert(m > 0, "the vehicle mass m must be positive");
  port.v = v;
  der(s) = v;
  der(v) = a;
  m * a = port.f;
  annotation(Documentation(info="<html><p>Chassis as a point mass on the racing line (paper Eq. 2): <pre>ds/dt = v
dv/dt = a
m a = sum of the port forces</pre></p></html>"));
end PointMass;
