within LapSim.Components;
model IdealGear "Fixed lossless ratio, such as the final drive"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter LapSim.Types.Ratio ratio "Ratio input speed / output speed";
equation
  port_a.w = ratio * port_b.w;
  port_b.tau = -ratio * port_a.tau;
end IdealGear;
