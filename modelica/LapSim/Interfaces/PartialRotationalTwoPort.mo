within LapSim.Interfaces;
partial model PartialRotationalTwoPort "Shaft element between a driving and a driven rotational port"
  LapSim.Interfaces.RotationalPort port_a "Driving side (engine side)";
  LapSim.Interfaces.RotationalPort port_b "Driven side (wheel side)";
  annotation(Documentation(info="<html><p>Shaft element between a driving port_a and a driven port_b; the power into it is <pre>P = tau_a w_a + tau_b w_b</pre></p></html>"));
end PartialRotationalTwoPort;
