within LapSim.Vehicles;
model PointMassCar "Point-mass car of the paper: engine table, gearbox, final drive, driveline loss, wheel, chassis, drag, rolling resistance, brake"
  extends LapSim.Vehicles.PartialCar;
  LapSim.Components.Engine engine(n_table = 16, speed_table = engine_speed_table,
    torque_table = engine_torque_table, speed_limit = rev_limit, braking_torque = engine_braking_torque,
    limiter_band = rev_limiter_band, throttle_position = throttle);
  LapSim.Components.AerodynamicDrag drag(rho = air_density, cd = drag_coefficient, area = frontal_area);
  LapSim.Components.RollingResistance rolling(m = mass, g = gravity, u0 = rolling_resistance_u0, u1 = rolling_resistance_u1);
equation
  connect(engine.crankshaft, gearbox.port_a);
  connect(drag.port, body.port);
  connect(rolling.port, body.port);
  engine_speed = engine.engine_speed;
  engine_torque = engine.torque;
  drag_force = drag.f_resist;
  rolling_force = rolling.f_resist;
  annotation(experiment(StartTime = 0, StopTime = 60, Tolerance = 1e-6, Interval = 0.05),
    Documentation(info="<html><p>The point-mass car of the paper (Eqs. 2, 3, 9-11): <pre>m dv/dt = F_e - 1/2 rho C_d A v|v| - (u0 + u1 v^2) m g - F_b
F_e = eta i_g i_f tau_engine / R_R</pre></p></html>"));
end PointMassCar;
