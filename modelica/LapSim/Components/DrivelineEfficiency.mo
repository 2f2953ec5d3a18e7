within LapSim.Components;
model DrivelineEfficiency "Constant-efficiency loss that acts in both directions of power flow"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter LapSim.Types.Efficiency efficiency "Driveline efficiency eta in (0, 1]";
  LapSim.Types.Ratio transmitted "Torque ratio: eta when the engine drives, 1/eta when the wheels drive";
equation
  assert(efficiency > 0 and efficiency <= 1, "the driveline efficiency must be in (0, 1]");
  port_a.w = port_b.w;
  transmitted = if port_a.tau * port_a.w >= 0 then efficiency else 1 / efficiency;
  port_b.tau = -transmitted * port_a.tau;
  annotation(Documentation(info="<html><p>Constant-efficiency loss in both directions of power flow: <pre>w_a = w_b
tau_b = -eta tau_a      if tau_a w_a &gt;= 0 (engine drives)
tau_b = -tau_a / eta    otherwise (wheels drive)</pre></p></html>"));
end DrivelineEfficiency;
