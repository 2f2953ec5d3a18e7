within LapSim.Components;
model EquivalentInertia "Rotating wheels and driveline as an extra mass on the chassis (textbook Eq. 4.17)"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter Real crankshaft_inertia(unit = "kg.m2") = 0 "Engine and gearbox input inertia, on the crankshaft";
  parameter Real wheels_inertia(unit = "kg.m2") = 0 "Inertia of all wheels and axles together";
  parameter LapSim.Types.Length radius "Rolling radius";
  input LapSim.Types.Ratio overall_ratio "Gearbox times final drive ratio of the engaged gear";
  input LapSim.Types.Acceleration acceleration "Chassis acceleration";
  LapSim.Types.Mass equivalent_mass "Translational equivalent of the rotating inertias";
equation
  equivalent_mass = (wheels_inertia + crankshaft_inertia * overall_ratio ^ 2) / radius ^ 2;
  f_resist = equivalent_mass * acceleration;
  annotation(Documentation(info="<html><p>Rotating wheels and driveline as an extra mass on the chassis (textbook Eq. 4.17): <pre>m_eq = (J_wheels + J_crank i^2) / R^2
F = m_eq a</pre></p></html>"));
end EquivalentInertia;
