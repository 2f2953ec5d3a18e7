within LapSim.Longitudinal;
model TractionLimit "Longitudinal tyre force limited by friction on the axle load, |F_x| <= mu F_z (textbook Eq. 4.21)"
  parameter LapSim.Types.Ratio mu(min = 0) "Tyre-road friction coefficient of the axle";
  input LapSim.Types.Force demanded_force "Force the powertrain or the brakes ask of the axle (positive forward)";
  input LapSim.Types.Force normal_load "Normal load on the axle F_z, e.g. from AxleLoads";
  LapSim.Types.Force force "Force the tyres can deliver";
equation
  force = max(-mu * max(0, normal_load), min(mu * max(0, normal_load), demanded_force));
  annotation(Documentation(info="<html>
<p>F_x = min(max(F_demanded, -&mu; F_z), &mu; F_z) (Eq. 4.21 as a bound): on a slippery road or at
low speed the traction of the driven axle, not the engine, limits the acceleration. A lifted
axle (F_z &lt; 0) carries no force.</p>
</html>"));
end TractionLimit;
