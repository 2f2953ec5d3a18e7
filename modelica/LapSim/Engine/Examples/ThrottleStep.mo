within LapSim.Engine.Examples;
model ThrottleStep "Example 3.2: the linearised six-cylinder engine of Table 3.1 (600 rpm) after a 1 deg throttle step"
  // Table 3.1 in SI (names differ from the component's: pymoca binds x = x to itself): lb = 0.45359237 kg, psi = 6894.757 Pa, ft.lbf = 1.3558179 N.m, rpm = pi/30 rad/s.
  parameter Real throttle_airflow_gain(unit = "kg/(s.rad)", min = 0) = 0.14438293566853588 "20 (lb/h)/deg";
  parameter Real manifold_time_constant(unit = "s", min = 0) = 0.21 "0.21 s";
  parameter Real manifold_pressure_gain(unit = "Pa/kg", min = 0) = 42463663.95932569 "0.776 psi/s per lb/h";
  parameter Real pumping_gain(unit = "kg/rad", min = 0) = 9.625529044569059e-05 "0.08 (lb/h)/rpm";
  parameter Real pressure_torque_gain(unit = "N.m/Pa") = 0.002629140548160138 "13.37 ft.lbf/psi";
  parameter Real spark_torque_gain(unit = "N.m/rad") = 776.8264622747555 "10 ft.lbf/deg";
  parameter Real fuel_torque_gain(unit = "N.m/kg") = 109.399849272 "36.6 ft.lbf/lbm";
  parameter Real rotational_time_constant(unit = "s", min = 0) = 3.98 "3.98 s";
  parameter Real rotational_gain(unit = "1/(kg.m2)", min = 0) = 5.190348418607196 "67.2 rpm/(ft.lbf s)";
  parameter Real throttle_step(unit = "rad") = 0.017453292519943295 "Throttle angle step at t = 0 (1 deg)";
  output Real manifold_pressure(unit = "Pa") "Manifold pressure increment";
  output LapSim.Types.AngularVelocity engine_speed "Engine speed increment";
  output Real air_mass_flow(unit = "kg/s") "Throttle air mass flow increment";
  LapSim.Engine.LinearizedEngine engine(K_theta = throttle_airflow_gain, tau_P = manifold_time_constant, K_P = manifold_pressure_gain, K_N = pumping_gain, G_P = pressure_torque_gain,
    G_delta = spark_torque_gain, G_f = fuel_torque_gain, tau_R = rotational_time_constant, K_R = rotational_gain, throttle_angle = throttle_step,
    spark_advance = 0, delayed_fuel = 0, disturbance_torque = 0);
equation
  manifold_pressure = engine.manifold_pressure;
  engine_speed = engine.engine_speed;
  air_mass_flow = engine.air_mass_flow;
  annotation(experiment(StartTime = 0, StopTime = 3, Tolerance = 1e-8, Interval = 0.005),
    Documentation(info="<html>
<p>Problem 2(b) of Chapter 3: a unit (1 deg) throttle step into Eq. 3.12 with Table 3.1's values;
spark, fuel and load stay at the operating point. The steady state is -A^-1 B_u of the (P, N)
subsystem: Delta P = K_P K_theta/(1/tau_P + K_P K_N K_R G_P tau_R) per unit of theta and
Delta N = K_R G_P tau_R Delta P.</p>
</html>"));
end ThrottleStep;
