within LapSim.Components;
model AerodynamicDrag "Aerodynamic drag F_d = 1/2 rho Cd A v|v| (paper Eq. 9)"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Density rho "Air density";
  parameter LapSim.Types.Ratio cd "Drag coefficient";
  parameter LapSim.Types.Area area "Frontal area";
equation
  assert(rho >= 0 and cd >= 0 and area >= 0, "air density, drag coefficient and frontal area must not be negative");
  f_resist = 0.5 * rho * cd * area * port.v * abs(port.v);
  annotation(Documentation(info="<html><p>Aerodynamic drag (paper Eq. 9): <pre>F_d = 1/2 rho C_d A v |v|</pre></p></html>"));
end AerodynamicDrag;
