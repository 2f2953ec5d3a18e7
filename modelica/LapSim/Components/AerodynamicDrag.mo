within LapSim.Components;
model AerodynamicDrag "Aerodynamic drag F_d = 1/2 rho Cd A v|v| (paper Eq. 9)"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Density rho "Air density";
  parameter LapSim.Types.Ratio cd "Drag coefficient";
  parameter LapSim.Types.Area area "Frontal area";
equation
  f_resist = 0.5 * rho * cd * area * port.v * abs(port.v);
end AerodynamicDrag;
