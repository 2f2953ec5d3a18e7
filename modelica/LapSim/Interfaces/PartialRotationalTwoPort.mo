within LapSim.Interfaces;
partial model PartialRotationalTwoPort "Shaft element between a driving and a driven rotational port"
  LapSim.Interfaces.RotationalPort port_a "Driving side (engine side)";
  LapSim.Interfaces.RotationalPort port_b "Driven side (wheel side)";
end PartialRotationalTwoPort;
