within LapSim.Components;
model IdealGear "Fixed lossless ratio, such as the final drive"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter LapSim.Types.Ratio ratio "Ratio input speed / output speed";
equation
  port_a.w = ratio * port_b.w;
  port_b.tau = -ratio * port_a.tau;
  annotation(Documentation(info="<html><p>Fixed lossless ratio i, such as the final drive: <pre>w_a = i w_b
tau_b = -i tau_a</pre></p></html>"));
end IdealGear;
