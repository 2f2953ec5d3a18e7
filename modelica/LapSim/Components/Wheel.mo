within LapSim.Components;
model Wheel "Rolling wheel without slip: turns axle torque into thrust, F_e = tau / R_R (paper Eq. 3)"
  parameter LapSim.Types.Length radius "Effective rolling radius R_R";
  LapSim.Interfaces.RotationalPort axle "Driven axle";
  LapSim.Interfaces.TranslationalPort contact "Tyre contact, attached to the chassis";
  LapSim.Types.Force thrust "Longitudinal force on the chassis";
equation
  contact.v = radius * axle.w;
  thrust = axle.tau / radius;
  contact.f = -thrust;
end Wheel;
