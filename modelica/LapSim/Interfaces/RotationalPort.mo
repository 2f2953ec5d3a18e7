within LapSim.Interfaces;
connector RotationalPort "Rotational power bond: effort torque, flow angular velocity (power = tau*w)"
  LapSim.Types.AngularVelocity w "Angular velocity of the shaft";
  flow LapSim.Types.Torque tau "Torque flowing into the component";
end RotationalPort;
