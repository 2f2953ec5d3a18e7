within LapSim.Components;
model CorneringDrag "Induced drag of the tyre slip angle in a corner: F_y^2 / C_alpha, with F_y = m v^2 kappa"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Mass m "Vehicle mass";
  parameter Real compliance(unit = "rad/N") = 0 "Inverse of the total cornering stiffness, 1/C_alpha (0 switches the effect off)";
  input Real path_curvature(unit = "1/m") "Path curvature kappa";
  LapSim.Types.Force lateral_force "Lateral tyre force m v^2 kappa";
equation
  lateral_force = m * port.v ^ 2 * path_curvature;
  f_resist = compliance * lateral_force ^ 2;
  annotation(Documentation(info="<html><p>Induced drag of the tyre slip angle in a corner of curvature kappa: <pre>F_y = m v^2 kappa
F_c = F_y^2 / C_alpha</pre></p></html>"));
end CorneringDrag;
