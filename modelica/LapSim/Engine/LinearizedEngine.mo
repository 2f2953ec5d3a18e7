within LapSim.Engine;
model LinearizedEngine "Linearised engine dynamics: airflow, manifold pressure and engine speed increments (textbook Eqs. 3.1-3.8, 3.12)"
  parameter Real K_theta(unit = "kg/(s.rad)", min = 0) "Airflow sensitivity to throttle angle, K_theta";
  parameter Real tau_P(unit = "s", min = 0) "Manifold filling time constant, tau_P";
  parameter Real K_P(unit = "Pa/kg", min = 0) "Manifold pressure rate per air mass flow, K_P";
  parameter Real K_N(unit = "kg/rad", min = 0) "Pumped air mass flow per engine speed, K_N";
  parameter Real G_P(unit = "N.m/Pa") "Torque per manifold pressure, G_P";
  parameter Real G_delta(unit = "N.m/rad") "Torque per spark advance, G_delta";
  parameter Real G_f(unit = "N.m/kg") "Torque per delayed fuel, G_f";
  parameter Real tau_R(unit = "s", min = 0) "Rotational time constant (friction and pumping), tau_R";
  parameter Real K_R(unit = "1/(kg.m2)", min = 0) "Rotational gain, 1/J_e in SI units, K_R";
  input Real throttle_angle(unit = "rad") "Throttle angle increment, Delta theta";
  input Real spark_advance(unit = "rad") "Spark advance increment, Delta delta";
  input Real delayed_fuel(unit = "kg") "Delayed fuel increment, Delta F_d";
  input LapSim.Types.Torque disturbance_torque "Load torque increment, T_d";
  Real air_mass(unit = "kg", start = 0, fixed = true) "Air mass admitted since the operating point, x1 = m_a";
  Real manifold_pressure(unit = "Pa", start = 0, fixed = true) "Manifold pressure increment, x2 = Delta P";
  LapSim.Types.AngularVelocity engine_speed(start = 0, fixed = true) "Engine speed increment, x3 = Delta N";
  Real air_mass_flow(unit = "kg/s") "Throttle air mass flow increment K_theta Delta theta";
  LapSim.Types.Torque combustion_torque "Combustion torque increment T_c = G_P P + G_f F_d + G_delta delta";
equation
  air_mass_flow = K_theta * throttle_angle;
  der(air_mass) = air_mass_flow;
  der(manifold_pressure) = K_P * (air_mass_flow - K_N * engine_speed) - manifold_pressure / tau_P;
  combustion_torque = G_P * manifold_pressure + G_f * delayed_fuel + G_delta * spark_advance;
  der(engine_speed) = K_R * (combustion_torque - disturbance_torque) - engine_speed / tau_R;
  annotation(Documentation(info="<html>
<p>x = [m_a, Delta P, Delta N], u = [Delta theta, Delta delta, Delta F_d], v = T_d (Eq. 3.11):</p>
<pre>  dm_a/dt  = K_theta theta
  dP/dt    = -P/tau_P - K_P K_N N + K_P K_theta theta                 (3.2)
  dN/dt    = K_R G_P P - N/tau_R + K_R G_delta delta + K_R G_f F_d - K_R T_d   (3.8)</pre>
<p>which is x' = A x + B_u u + b_v v with the matrices of Eq. 3.12. The IP-stroke delay of 2T on
the delayed inputs (Problem 3) is not included, as in Eq. 3.12.</p>
</html>"));
end LinearizedEngine;
