within LapSim.Components;
model Wheel "Rolling wheel without slip: turns axle torque into thrust, F_e = tau / R_R (paper Eq. 3)"
  parameter LapSim.Types.Length radius "Effective rolling radius R_R";
  LapSim.Interfaces.RotationalPort axle "Driven axle";
  LapSim.Interfaces.TranslationalPort contact "Tyre contact, attached to the chassis";
  LapSim.Types.Force thrust "Longitudinal force on the chassis";
equation
  assert(radius > 0, "the rolling radius must be positive");
  contact.v = radius * axle.w;
  thrust = axle.tau / radius;
  contact.f = -thrust;
  annotation(Documentation(info="<html><p>Rolling wheel without slip (paper Eq. 3): <pre>v = R_R w
F_e = tau / R_R</pre></p></html>"));
end Wheel;
