within LapSim.Longitudinal;
model TractiveForce "Tyre force F_x applied to the chassis from an input (positive forward)"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  input LapSim.Types.Force force "Tractive force F_xf + F_xr, positive forward";
equation
  f_resist = -force;
  annotation(Documentation(info="<html>
<p>f_resist = -F_x: a resistance with the opposite sign, so it pushes the chassis port forward
with F_x (the F_xf + F_xr term of Eq. 4.4).</p>
</html>"));
end TractiveForce;
