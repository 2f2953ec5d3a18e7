within LapSim.Interfaces;
connector RotationalPort "Rotational power bond: effort torque, flow angular velocity (power = tau*w)"
  LapSim.Types.AngularVelocity w "Angular velocity of the shaft";
  flow LapSim.Types.Torque tau "Torque flowing into the component";
  annotation(Documentation(info="<html><p>Rotational power bond, effort torque and flow angular velocity: <pre>P = tau w</pre> Velocity-based, so connected systems stay index 1.</p></html>"));
end RotationalPort;
