within LapSim.Components;
model DrivelineEfficiency "Constant-efficiency loss that acts in both directions of power flow"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter LapSim.Types.Efficiency efficiency "Driveline efficiency eta in (0, 1]";
  LapSim.Types.Ratio transmitted "Torque ratio: eta when the engine drives, 1/eta when the wheels drive";
equation
  port_a.w = port_b.w;
  transmitted = if port_a.tau * port_a.w >= 0 then efficiency else 1 / efficiency;
  port_b.tau = -transmitted * port_a.tau;
end DrivelineEfficiency;
